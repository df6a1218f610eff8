"""Figures of ``cosim sweep``: the chapter's Figure 7 and a mismatch-robustness plot.

``figure7.png``
    Like the chapter's Figure 7 (sensitivity analysis on the control horizon): the steady-state
    oscillation of the pendulum (RMS of alpha over the settled windows, and max |alpha| after the
    catch, transients included), of the arm (RMS of theta - theta_ref) and the control energy
    (sum Vm^2 dt) against ``controller.m`` (or the first numeric grid parameter); one line per
    value of the other grid parameters (e.g. ``controller.tuning``), mean over the random samples.
    A point where every sample fell has no steady state: its fall time (median over its samples)
    is in a panel of its own at the bottom.
``robustness.png``
    For each ``--random`` parameter: the pendulum oscillation of each sample against the drawn
    value (fallen samples as red x on a strip above the axes), and a histogram of the oscillation of the samples
    that stayed up, with the fell fraction in the title.

``robustness_map.png``
    For a grid with exactly two numeric parameters (e.g. ``plant.tau_coulomb`` x
    ``plant.V_deadzone``) and any categorical ones (e.g. ``controller.tuning``): one column per
    value of the categorical ones, rows = balance kept (the fraction of the cell's runs that did
    not fall), the arm error at level end (``theta_err_level_end_deg``) and max |alpha| after
    catch + settle (``alpha_max_all_deg``), as heatmaps over the two numeric parameters with one
    colour scale per row (:func:`map_grids`; cells of runs that fell or failed are grey).

Points whose run failed (an ``error``) are left out of all of them: they are failures, not falls.
:func:`replot` draws them again from a sweep's folder (``python -m cosim.sweep.plots FOLDER``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _num(v) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and v is not None else math.nan


def _groups(rows, others):
    keys = []
    for r in rows:
        k = tuple(r.get(o) for o in others)
        if k not in keys:
            keys.append(k)
    return keys


def _label(others, key) -> str:
    return ", ".join(f"{o.split('.')[-1]}={v}" for o, v in zip(others, key, strict=True)) or "all"


MAP_ROWS = (("kept", "balance kept (fraction not fallen)"),
            ("theta_err_level_end_deg", "arm error at level end, max (deg)"),
            ("alpha_max_all_deg", r"max $|\alpha|$ after catch + settle (deg)"))


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def map_axes(rows: list[dict], names: list[str]) -> tuple[str, str, list[str]] | None:
    """(x, y, categorical names) of a robustness map: the grid has exactly two numeric parameters."""
    numeric = [n for n in names if all(_is_number(r.get(n)) for r in rows)]
    if len(numeric) != 2:
        return None
    return numeric[0], numeric[1], [n for n in names if n not in numeric]


def map_grids(rows: list[dict], names: list[str]) -> dict | None:
    """The tables :func:`write_sweep_figures` draws in ``robustness_map.png``: ``{"x", "y", "xs",
    "ys", "columns": {categorical key: {metric: array (len(ys), len(xs))}}}`` for the metrics of
    :data:`MAP_ROWS`, the mean over the runs of a cell (``kept``: the fraction that did not fall;
    the others over the runs that stayed up, NaN if none did); failed runs are left out."""
    axes = map_axes(rows, names)
    if axes is None:
        return None
    x, y, cats = axes
    xs, ys = sorted({_num(r[x]) for r in rows}), sorted({_num(r[y]) for r in rows})
    columns = {}
    for key in _groups(rows, cats):
        grids = {m: np.full((len(ys), len(xs)), math.nan) for m, _ in MAP_ROWS}
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                cell = [r for r in rows if tuple(r.get(c) for c in cats) == key
                        and _num(r[x]) == xv and _num(r[y]) == yv and not r.get("error")]
                if not cell:
                    continue
                grids["kept"][i, j] = np.mean([0.0 if r.get("fell") else 1.0 for r in cell])
                for m, _ in MAP_ROWS[1:]:
                    up = [_num(r.get(m)) for r in cell if not r.get("fell")]
                    up = [v for v in up if math.isfinite(v)]
                    grids[m][i, j] = np.mean(up) if up else math.nan
        columns[key] = grids
    return {"x": x, "y": y, "categorical": cats, "xs": xs, "ys": ys, "columns": columns}


def _cell_text(metric: str, value: float, kept: float) -> str:
    if metric == "kept":
        return {1.0: "up", 0.0: "fell"}.get(value, f"{value:.2g}") if math.isfinite(value) else "failed"
    if math.isfinite(value):
        return f"{value:.2f}"
    return "fell" if kept == 0 else "failed" if not math.isfinite(kept) else ""


def _write_map(plt, data: dict, out_dir: Path, title: str) -> Path:
    keys = list(data["columns"])
    xs, ys = data["xs"], data["ys"]
    from ..figstyle import WIDTH, save

    size = (max(WIDTH, 1.6 + (0.6 * len(xs) + 1.2) * len(keys)), 1.6 + (0.34 * len(ys) + 0.6) * len(MAP_ROWS))
    fig, axs = plt.subplots(len(MAP_ROWS), len(keys), figsize=size, squeeze=False, layout="constrained")
    readable = len(xs) <= 12 and len(ys) <= 12
    for ri, (metric, label) in enumerate(MAP_ROWS):
        vals = np.concatenate([data["columns"][k][metric].ravel() for k in keys])
        finite = vals[np.isfinite(vals)]
        lo, hi = (0.0, 1.0) if metric == "kept" else ((float(finite.min()), float(finite.max())) if finite.size
                                                      else (0.0, 1.0))
        cmap = plt.get_cmap("RdYlGn" if metric == "kept" else "viridis").with_extremes(bad="0.8")
        for ci, key in enumerate(keys):
            ax = axs[ri, ci]
            grid = data["columns"][key][metric]
            im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap=cmap, vmin=lo,
                           vmax=hi if hi > lo else lo + 1e-9)
            if readable:
                for i in range(len(ys)):
                    for j in range(len(xs)):
                        v = grid[i, j]
                        ax.text(j, i, _cell_text(metric, v, data["columns"][key]["kept"][i, j]),
                                ha="center", va="center", fontsize=6.5,
                                color="black" if metric == "kept" or not math.isfinite(v)
                                or v > lo + 0.6 * (hi - lo) else "white")
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7, rotation=45)
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
            if ri == 0 and data["categorical"]:
                ax.set_title(_label(data["categorical"], key), fontsize=9)
            if ri == len(MAP_ROWS) - 1:
                ax.set_xlabel(param_label(data["x"]), fontsize=8)
            if ci == 0:
                ax.set_ylabel(param_label(data["y"]), fontsize=8)
            ax.grid(False)
        fig.colorbar(im, ax=list(axs[ri, :]), fraction=0.04, pad=0.02).set_label(label, fontsize=7)
    fig.suptitle(f"robustness map - {title}", fontsize=10)
    return save(fig, out_dir / "robustness_map.png")


def param_label(name: str) -> str:
    """``instance.variable`` with its unit from the FMUs' variable tables: ``plant.tau_coulomb
    (N.m)``; the name alone where no unit is known."""
    inst, _, var = name.rpartition(".")
    unit = None
    try:
        if inst == "plant":
            from plant_fmu.build import VARIABLES

            unit = next((v.unit for v in VARIABLES if v.name == var), None)
        elif inst == "controller":
            from ihmpc_fmu.fmu.variables import variables

            unit = next((v.unit for v in variables() if v.name == var), None)
    except ImportError:  # pragma: no cover - the FMU packages are part of the project
        unit = None
    if name == "controller.m":
        return "control horizon m (samples)"
    return f"{name} ({unit})" if unit and unit != "1" else name


FIG7_PANELS = (("alpha_max_all_deg", r"max $|\alpha|$ (deg)", "pendulum: max |alpha| after catch + settle"),
               ("alpha_rms_deg", r"$\alpha$ RMS (deg)", "pendulum: RMS over the settled windows"),
               ("theta_err_rms_deg", r"$\theta-\theta_{ref}$ RMS (deg)", "arm: RMS over the settled windows"),
               ("energy", r"$\sum V_m^2\,\Delta t$ (V$^2$ s)", "control energy after the catch"))


def _figure7(plt, rows: list[dict], names: list[str], xname: str, out_dir: Path, title: str) -> Path:
    """Figure 7: one line per value of the other grid parameters (mean over the random samples,
    the spread as error bars); where every sample of a point fell, its fall time in a panel of
    its own (no steady state to show above)."""
    from matplotlib.ticker import MaxNLocator

    from ..figstyle import WIDTH, save

    others = [n for n in names if n != xname]
    falls = any(r.get("fell") for r in rows)
    npan = len(FIG7_PANELS) + (1 if falls else 0)
    fig, axs = plt.subplots(npan, 1, sharex=True, figsize=(WIDTH, 1.55 * npan + 1.3), layout="constrained")
    handles = {}
    all_x = sorted({_num(r[xname]) for r in rows})
    for gi, key in enumerate(_groups(rows, others)):
        color = f"C{gi % 10}"
        sel = [r for r in rows if tuple(r.get(o) for o in others) == key]
        xs = sorted({_num(r[xname]) for r in sel})
        for ax, (metric, _ylabel, _note) in zip(axs, FIG7_PANELS, strict=False):
            ys, es = [], []
            for x in xs:
                up = [_num(r.get(metric)) for r in sel if _num(r[xname]) == x and not r.get("fell")]
                up = [v for v in up if math.isfinite(v)]
                ys.append(np.mean(up) if up else math.nan)
                es.append(np.std(up) if len(up) > 1 else 0.0)
            if not np.any(np.isfinite(ys)):
                continue  # nothing stayed up in this group: it is only in the fall panel
            if any(e > 0 for e in es):
                art = ax.errorbar(xs, ys, yerr=es, fmt="-o", color=color, ms=3.5, lw=1, capsize=2)
            else:
                art = ax.plot(xs, ys, "-o", color=color, ms=3.5, lw=1)[0]
            handles.setdefault(("up", key), (art, _label(others, key)))
        if falls:
            fx, ft = [], []
            for x in xs:
                at = [r for r in sel if _num(r[xname]) == x]
                down = [_num(r.get("fall_time")) for r in at if r.get("fell")]
                down = [v for v in down if math.isfinite(v)]
                if down:
                    fx.append(x)
                    ft.append(float(np.median(down)))
            if fx:
                art = axs[-1].plot(fx, ft, "x", color=color, ms=6, mew=1.8)[0]
                handles.setdefault(("fell", key), (art, f"fell: {_label(others, key)} (median fall time)"))
    for ax, (_m, ylabel, note) in zip(axs, FIG7_PANELS, strict=False):
        ax.set_ylabel(ylabel)
        ax.set_title(note, fontsize=7.5, loc="left", color="0.3", pad=2)
    if falls:
        axs[-1].set_ylabel("fall time (s)")
        axs[-1].set_ylim(bottom=0)
        axs[-1].set_title("points where every run fell (no steady state above)", fontsize=7.5, loc="left",
                          color="0.3", pad=2)
    axs[-1].set_xlabel(param_label(xname))
    axs[-1].xaxis.set_major_locator(MaxNLocator(integer=True) if all(float(x).is_integer() for x in all_x)
                                    else MaxNLocator())
    if len(all_x) <= 16:
        axs[-1].set_xticks(all_x)
    fig.suptitle(f"Figure 7: sensitivity analysis on {param_label(xname)}\n{title}")
    fig.legend([h for h, _ in handles.values()], [lab for _, lab in handles.values()], loc="outside lower center",
               ncol=min(3, max(1, len(handles))), frameon=False)
    return save(fig, out_dir / "figure7.png")


def _robustness(plt, rows: list[dict], names: list[str], random: list[str], failed: int, out_dir: Path,
                title: str) -> Path:
    """For each --random parameter the settled alpha RMS of every sample against the drawn value
    (fallen samples as red x on a strip above the axes), and a histogram of the samples that
    stayed up."""
    from matplotlib.lines import Line2D

    from ..figstyle import WIDTH, save

    metric = "alpha_rms_deg"
    npan = len(random) + 1
    ncol = min(3, npan)
    nrow = -(-npan // ncol)
    fig, grid_axs = plt.subplots(nrow, ncol, figsize=(WIDTH, 2.6 * nrow + 1.2), squeeze=False, layout="constrained")
    flat = list(grid_axs.ravel())
    for ax in flat[npan:]:
        ax.set_visible(False)
    axs = flat[:npan]
    keys = _groups(rows, names)
    handles = {}
    any_fell = False
    every = [v for v in (_num(r.get(metric)) for r in rows if not r.get("fell")) if math.isfinite(v)]
    bins = np.histogram_bin_edges(every, bins=min(30, max(5, len(every) // 3))) if every else 10  # shared by the groups
    for gi, key in enumerate(keys):
        sel = [r for r in rows if tuple(r.get(o) for o in names) == key]
        color = f"C{gi % 10}"
        label = _label(names, key) if names else "samples"
        for ax, rn in zip(axs, random, strict=False):
            up = [r for r in sel if not r.get("fell")]
            down = [r for r in sel if r.get("fell")]
            art = ax.plot([_num(r[rn]) for r in up], [_num(r.get(metric)) for r in up], "o", ms=3, color=color,
                          alpha=0.75)[0]
            handles.setdefault(key, (art, label))
            if down:
                any_fell = True
                ax.plot([_num(r[rn]) for r in down], [1.04] * len(down), "x", color="tab:red", ms=5, clip_on=False,
                        transform=ax.get_xaxis_transform())
        vals = [_num(r.get(metric)) for r in sel if not r.get("fell")]
        vals = [v for v in vals if math.isfinite(v)]
        if vals:
            axs[-1].hist(vals, bins=bins, color=color, alpha=0.6)
    for ax, rn in zip(axs, random, strict=False):
        ax.set_xlabel(param_label(rn))
        ax.set_ylabel(r"$\alpha$ RMS, settled (deg)")
    fell = sum(1 for r in rows if r.get("fell"))
    axs[-1].set_xlabel(r"$\alpha$ RMS, settled (deg)")
    axs[-1].set_ylabel("samples (count)")
    axs[-1].set_title(f"fell: {fell}/{len(rows)} ({100.0 * fell / len(rows):.0f} %)"
                      + (f"; {failed} failed, not shown" if failed else ""), fontsize=8)
    legend = list(handles.values())
    if any_fell:
        legend.append((Line2D([], [], ls="", marker="x", color="tab:red"), "fell (above the axes)"))
    fig.suptitle(f"Mismatch robustness: pendulum oscillation against each drawn parameter\n{title}")
    fig.legend([h for h, _ in legend], [lab for _, lab in legend], loc="outside lower center",
               ncol=min(4, len(legend)), frameon=False)
    return save(fig, out_dir / "robustness.png")


def write_sweep_figures(rows: list[dict], names: list[str], random: list[str], out_dir: str | Path,
                        title: str = "") -> list[Path]:
    """``figure7.png`` (a numeric grid parameter), ``robustness.png`` (``--random`` parameters),
    ``robustness_map.png`` (two numeric grid parameters) from the rows of ``sweep.csv``."""
    from ..figstyle import figure_style

    out_dir = Path(out_dir)
    files: list[Path] = []
    failed = sum(1 for r in rows if r.get("error"))
    rows = [r for r in rows if not r.get("error")]  # a failed run neither stayed up nor fell
    if not rows:
        return files
    numeric = [n for n in names if all(isinstance(r.get(n), int | float) and not isinstance(r.get(n), bool)
                                       for r in rows)]
    xname = "controller.m" if "controller.m" in numeric else (numeric[0] if numeric else None)
    with figure_style() as plt:
        if xname is not None:
            files.append(_figure7(plt, rows, names, xname, out_dir, title))
        if random:
            files.append(_robustness(plt, rows, names, random, failed, out_dir, title))
        data = map_grids(rows, names)
        if data is not None:
            files.append(_write_map(plt, data, out_dir, title))
    return files


def replot(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Draw a sweep's figures again from its saved files, without running anything.

    Parameters
    ----------
    folder : str or Path
        The folder ``cosim sweep --out`` wrote: ``sweep.csv`` and ``sweep.json``.
    out : str or Path, optional
        Where to write the PNG files; default ``folder``.

    Returns
    -------
    list of Path
        The figures the sweep's parameters call for: ``figure7.png``, ``robustness.png``,
        ``robustness_map.png``.
    """
    import json

    from .storage import read_sweep_csv

    folder = Path(folder)
    manifest = json.loads((folder / "sweep.json").read_text())
    names = [n for n, _ in manifest.get("grid", [])]
    random = [n for n, _ in manifest.get("random", [])]
    title = f"{manifest.get('scenario', '')} scenario"
    return write_sweep_figures(read_sweep_csv(folder / "sweep.csv"), names, random, Path(out or folder), title=title)


if __name__ == "__main__":
    import sys

    print("wrote " + ", ".join(str(p) for p in replot(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)))
