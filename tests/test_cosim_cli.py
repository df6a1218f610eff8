"""``cosim build`` and ``cosim scenarios``."""

from __future__ import annotations

from fmpy import read_model_description

from cosim import fmus
from cosim.cli import main


def test_build_writes_both_fmus(tmp_path, capsys):
    rc = main(["build", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 0
    assert (tmp_path / "RotaryPendulum.fmu").is_file()
    names = {v.name for v in read_model_description(str(tmp_path / "RotaryPendulum.fmu")).modelVariables}
    assert {"Vm", "tau_d", "theta", "alpha", "theta_true", "alpha_true", "alpha0"} <= names
    if fmus.builder_available(fmus.CONTROLLER_FMU):
        md = read_model_description(str(tmp_path / "IHMPCController.fmu"))
        names = {v.name for v in md.modelVariables}
        assert {"theta", "alpha", "theta_ref", "Vm", "mode", "qp_status", "delta_y_theta", "delta_i",
                "preset", "start_mode", "m"} <= names
        assert "IHMPCController.fmu" in out
    else:
        assert "not available yet" in err


def test_scenarios_lists_the_shipped_ones(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "balance" in out
