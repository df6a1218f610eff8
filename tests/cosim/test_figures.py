"""The figures: one size and resolution, legends that name what is drawn (and nothing that is not),
units on the axes, and every figure redrawn from the data files a run, a sweep or a study saved."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from cosim import figstyle

ROOT = Path(__file__).resolve().parents[2]


def png_size(path: Path) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", head[16:24])


@pytest.fixture
def captured(monkeypatch):
    """The figures as drawn (the save still writes the file)."""
    figs = []
    save = figstyle.save

    def keep(fig, path):
        figs.append(fig)
        labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        labels += [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
        fig.labels_ = labels
        fig.axis_labels_ = [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.get_visible()]
        return save(fig, path)

    monkeypatch.setattr(figstyle, "save", keep)
    return figs


def run_columns(n: int = 3000, dt: float = 0.002) -> tuple[dict, dict]:
    t = np.arange(n) * dt
    mode = np.where(t < 1.5, 0, 1).astype(float)
    vm = np.where(t < 1.5, 5 * np.sin(8 * t), 0.2 * np.sin(40 * t))
    vm[100] = vm[99] + 1.0  # one move at the limit, in swing-up
    cols = {"time": t, "theta": 0.1 * np.sin(t), "alpha": np.where(t < 1.5, np.pi - t, 0.01 * np.sin(3 * t)),
            "theta_ref": np.zeros(n), "Vm": vm, "mode": mode,
            **{s: 0.001 * np.cos(t) for s in ("delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")}}
    summary = {"catch_time": 1.5, "steady_balance": {
        "settled_time": 3.0, "Vm_std": 0.14, "Vm_tv_rate": 10.0, "du_limit_fraction": 0.0, "u_limit_fraction": 0.0,
        "limits": {"du_max": 1.0, "u_min": -12.0, "u_max": 12.0}}}
    return cols, summary


def test_figures_4_to_6_redrawn_from_a_run_folder_share_one_size_and_name_every_mark(tmp_path, captured):
    from cosim.figures import replot, replot_folder

    cols, summary = run_columns(1000)
    header = list(cols)
    np.savetxt(tmp_path / "result.csv", np.column_stack([cols[c] for c in header]), delimiter=",",
               header=",".join(header), comments="")
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "figures").mkdir()
    files = replot_folder(tmp_path, tmp_path / "figures")  # what `python -m cosim.figures` calls
    assert [p.name for p in files] == ["figure4_angles.png", "figure5_voltage.png", "figure6_slacks.png"]
    sizes = {png_size(p) for p in files}
    assert {w for w, _ in sizes} == {round(figstyle.WIDTH * figstyle.DPI)}, sizes
    assert len({h for _, h in sizes}) == 1, sizes  # one height too
    for fig in captured:
        assert "swing-up" in fig.labels_ and "catch (1.500 s)" in fig.labels_, fig.labels_
        for _xlabel, ylabel in fig.axis_labels_:
            assert "(" in ylabel and ")" in ylabel, ylabel  # a unit on every y axis
    fig4, fig5, fig6 = captured
    assert any("set point" in lab for lab in fig4.labels_)
    assert any("move limit" in lab for lab in fig5.labels_)
    assert not any(lab.startswith("delta_") for fig in captured for lab in fig.labels_)  # no raw names
    assert any("(deg)" in y for _, y in fig6.axis_labels_) and any("(deg/s)" in y for _, y in fig6.axis_labels_)
    with pytest.raises(FileNotFoundError, match="no result.csv"):
        replot(tmp_path / "figures")
    with pytest.raises(FileNotFoundError, match="no result.csv, sweep.json or domain.json to plot"):
        replot_folder(tmp_path / "figures")


def test_figure5_box_says_which_windows_it_counts_and_the_whole_run():
    from cosim.figures import effort_text

    steady = {"settled_time": 25.0, "Vm_std": 0.18, "Vm_tv_rate": 49.1, "du_limit_fraction": 0.0,
              "u_limit_fraction": 0.0, "limits": {"du_max": 1.0, "u_min": -12.0, "u_max": 12.0}}
    text = effort_text(steady, run_du_at_limit=15, moves=22499)
    assert text.startswith("settled balance (25.0 s):")
    assert "|du| at 1 V: 0.0 % of moves" in text
    assert "whole run: |du| at 1 V in 15 of 22499 moves" in text


def test_the_committed_domain_study_reads_back_to_its_areas():
    """domain_report.replot's input: domain.csv read back gives the areas domain.json recorded."""
    from cosim.studies.domain import DomainSettings
    from cosim.studies.domain_report import areas, read_table

    meta = json.loads((ROOT / "docs" / "studies" / "domain.json").read_text())
    st = meta["settings"]
    s = DomainSettings(size=st["size"], du_max=tuple(st["du_max"]), u_max=tuple(st["u_max"]),
                       controllers=tuple(st["controllers"]), duration=st["duration"], limits_size=st["limits_size"])
    rows = read_table(ROOT / "docs" / "studies" / "domain.csv")
    assert isinstance(rows[0]["held"], bool) and isinstance(rows[0]["alpha0_deg"], float)
    again = {(a["controller"], a["du_max"], a["u_max"]): a["area"] for a in areas(s, rows)}
    recorded = {(a["controller"], a["du_max"], a["u_max"]): a["area"] for a in meta["areas"]}
    assert again == pytest.approx(recorded)


def test_the_domain_figures_are_redrawn_from_a_study_folder(tmp_path, captured):
    from cosim.studies.domain import ALPHA0_RANGE_DEG, DomainSettings
    from cosim.studies.domain_report import COLUMNS, replot

    s = DomainSettings(size=5, du_max=(1.0,), u_max=(12.0, 5.0), controllers=("ihmpc", "lqr"), duration=1.0,
                       limits_size=3)
    lines = [",".join(COLUMNS)]
    for c, du, u in s.cases():
        n = s.grid_size(du, u)
        for ad in s.alpha_dot0(n):
            for a0 in s.alpha0_deg(n):
                held = int(abs(a0) < 0.6 * ALPHA0_RANGE_DEG[1])
                lines.append(f"{c},{'' if du is None else du},{u},{a0},{ad},{held},,,1.0,0,0,")
    (tmp_path / "domain.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "domain.json").write_text(json.dumps({"settings": {
        "size": 5, "du_max": [1.0], "u_max": [12.0, 5.0], "controllers": ["ihmpc", "lqr"], "duration": 1.0,
        "limits_size": 3}}))
    files = replot(tmp_path)
    assert [p.name for p in files] == ["domain.png", "domain_limits.png"]
    assert all(png_size(p)[0] == round(figstyle.WIDTH * figstyle.DPI) for p in files)
    main, limits = captured
    assert any(lab.startswith("IHMPC slacked: ") and "deg x rad/s held" in lab for lab in main.labels_)
    assert any("20 deg: a run that reaches it has fallen" in lab for lab in main.labels_)  # the dashed lines named
    titles = [ax.get_title() for ax in limits.axes]
    assert "(5 x 5)" in titles[0] and "(3 x 3)" in titles[1]  # each panel says its grid


def sweep_rows() -> list[dict]:
    rows = []
    for m in (3, 5, 7):
        rows.append({"controller.tuning": "default", "controller.m": m, "fell": 0, "fall_time": None,
                     "alpha_max_all_deg": 0.1 * m, "alpha_rms_deg": 0.01 * m, "theta_err_rms_deg": 1.0 / m,
                     "energy": 1.0 + m, "error": None})
        rows.append({"controller.tuning": "paper", "controller.m": m, "fell": 1, "fall_time": 0.5 + 0.1 * m,
                     "alpha_max_all_deg": None, "alpha_rms_deg": None, "theta_err_rms_deg": None, "energy": None,
                     "error": None})
    return rows


def test_figure7_legend_lists_only_what_is_drawn_and_ticks_are_the_horizons(tmp_path, captured):
    from cosim.sweep.plots import write_sweep_figures

    files = write_sweep_figures(sweep_rows(), ["controller.tuning", "controller.m"], [], tmp_path, title="t")
    assert [p.name for p in files] == ["figure7.png"]
    (fig,) = captured
    assert fig.labels_ == ["tuning=default", "fell: tuning=paper (median fall time)"]
    ticks = fig.axes[-1].get_xticks()
    assert list(ticks) == [3, 5, 7]
    assert fig.axes[-1].get_xlabel() == "control horizon m (samples)"
    falls = fig.axes[-1].lines[0].get_ydata()  # the fall panel: fall times, in seconds
    assert list(np.round(falls, 3)) == [0.8, 1.0, 1.2]


def test_robustness_axes_name_the_parameter_and_its_unit(tmp_path, captured):
    from cosim.sweep.plots import param_label, write_sweep_figures

    assert param_label("plant.tau_coulomb") == "plant.tau_coulomb (N.m)"
    assert param_label("plant.V_deadzone") == "plant.V_deadzone (V)"
    rng = np.random.default_rng(0)
    rows = [{"plant.tau_coulomb": float(c), "fell": 0, "alpha_rms_deg": 0.1 + c, "error": None}
            for c in rng.uniform(0, 0.01, 12)]
    rows[0]["fell"] = 1
    write_sweep_figures(rows, [], ["plant.tau_coulomb"], tmp_path, title="t")
    (fig,) = captured
    assert ("plant.tau_coulomb (N.m)", r"$\alpha$ RMS, settled (deg)") in fig.axis_labels_
    assert "fell (above the axes)" in fig.labels_
