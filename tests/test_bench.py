"""``cosim bench`` on a short run: every engine runs, bench.json has the contract keys, and the
in-process replay of the controller reproduces the FMU's voltage exactly."""

from __future__ import annotations

import json

from cosim.bench import TARGETS, format_table, run_bench
from cosim.cli import main


def test_bench_short_run(fmus, tmp_path):
    s = run_bench(tmp_path, scenario="balance", duration=1.0, fmu_dir=fmus["dir"], repeat=1, qp_samples=100,
                  log=lambda m: None)
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["rtf"] == s["rtf"]
    for key in ("rtf", "ratio_vs_libcosim", "ratio_vs_fmpy_ssp", "controller_step_p99_us", "rtf_native", "rtf_python",
                "controller_step_native_p50_us", "controller_step_native_p99_us", "controller_step_python_p50_us",
                "controller_step_python_p99_us", "ratio_vs_libcosim_python", "ratio_vs_fmpy_ssp_python"):
        assert isinstance(data[key], float) and data[key] > 0, (key, data["engines"])
    assert data["rtf"] == data["rtf_native"] and data["controllers"] == ["native", "python"]
    # the comparison system balances in every engine (else no ratio is made)
    for name in ("ours_ssp", "libcosim", "fmpy_ssp"):
        assert data["balance_fraction"][name] == 1.0 and data["balance_fraction_python"][name] == 1.0, name
    for name in ("ours", "ours_ssp", "libcosim", "fmpy_ssp"):
        e = data["engines"][name]
        assert "error" not in e and e["total_s"] > 0, e
    assert data["engines"]["ours"]["steps"] == 500
    # the same system: libcosim's state equals ours; fmpy.ssp's differs a little (it starts every
    # connector at 0 instead of exchanging the initial outputs, so its first controller sample differs)
    diffs = data["final_state_diff_vs_ours_ssp"]
    assert diffs["libcosim"] <= 1e-9 and diffs["fmpy_ssp"] < 0.05, diffs
    c = data["controller"]
    assert c["vm_max_abs_diff_vs_fmu"] == 0.0 and "NOT" not in c["code"]
    assert c["qp_balance"]["n"] == c["balance_samples"] > 0
    q = data["qp_solvers"]
    assert q["qps"] > 0 and q["piqp_dense"]["not_solved"] == 0
    assert q["piqp_sparse"]["max_rel_objective_diff_vs_piqp_dense"] < 1e-6
    assert set(data["targets"]) == set(TARGETS)
    text = format_table(data)
    assert "libcosim" in text and "target rtf" in text


def test_bench_bad_arguments_exit_2(capsys, tmp_path):
    assert main(["bench", "--out", str(tmp_path), "--repeat", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cosim bench: error: ") and len(err.splitlines()) == 1
    assert main(["bench", "--out", str(tmp_path), "--scenario", "nosuch"]) == 2
