"""The figures of a run (chapter Figures 4-6): ``figure4_angles.png``, ``figure5_voltage.png``
and ``figure6_slacks.png``, from its recorded columns and its summary (:mod:`cosim.results`).

:func:`replot` draws them again from a run's folder (``result.csv``, ``summary.json``,
``scenario.toml``) without running anything; ``python -m cosim.figures FOLDER`` redraws the
figures of a run, a sweep or a domain study (:func:`replot_folder`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ihmpc_fmu.outputs import FAULT, SWING_UP

from . import figstyle
from .figstyle import WIDTH, figure_style
from .metrics import event_times
from .results import ANGLE_COLUMNS

#: what each balance law is called in a title
BALANCE_LAWS = {"ihmpc": "IHMPC (slacked, Problem 1)", "ihmpc-hard": "IHMPC (hard terminal)",
                "lqmpc": "LQ-MPC + Kalman", "lqr": "LQR (stock)"}
#: the slacks by panel: (column, legend label) in output units; the pendulum is alpha, the arm theta
SLACK_PANELS = (
    ("output", (("delta_y_theta", r"$\delta_{y,\theta}$ (arm)"),
                       ("delta_y_alpha", r"$\delta_{y,\alpha}$ (pendulum)"))),
    ("unstable mode", (("delta_un_1", r"$\delta_{un,1}$ (arm, $x_{un}$ of $\theta$)"),
                              ("delta_un_2", r"$\delta_{un,2}$ (pendulum, $x_{un}$ of $\alpha$)"))),
    ("integrating", (("delta_i", r"$\delta_{i}$ (arm, $x_i$ of $\theta$)"),)),
)


def _param(scn, instance: str, name: str, default):
    inst = getattr(scn, "instances", {}).get(instance) if scn is not None else None
    p = inst.parameters.get(name) if inst is not None else None
    return default if p is None else p.value


def describe_controller(scn) -> str:
    """The balance law and the controller FMU of a run, for the figures' titles."""
    law = BALANCE_LAWS.get(str(_param(scn, "controller", "balance", "ihmpc")), "IHMPC")
    fmu = _param(scn, "controller", "fmu", None)
    inst = getattr(scn, "instances", {}).get("controller") if scn is not None else None
    fmu = Path(inst.fmu).stem if inst is not None else None
    return f"{law}" + (f", {fmu}.fmu" if fmu else "")


def _spans(mask: np.ndarray, t: np.ndarray):
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        yield t[a], t[min(b, len(t) - 1)]


def _phases(ax, t, mode, dist_events, catch_time) -> list:
    """Shade swing-up (grey) and fault (red), mark the catch and the disturbance pulses; returns
    the legend handles of what was drawn."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = []
    if mode is not None and len(t):
        for value, color, label in ((SWING_UP, "0.88", "swing-up"), (FAULT, "#f4cccc", "fault")):
            spans = list(_spans(mode == value, t))
            for a, b in spans:
                ax.axvspan(a, b, color=color, zorder=0, lw=0)
            if spans:
                handles.append(Patch(color=color, label=label))
    if catch_time is not None:
        ax.axvline(catch_time, color="tab:green", ls="--", lw=0.8)
        handles.append(Line2D([], [], color="tab:green", ls="--", lw=0.8, label=f"catch ({catch_time:.3f} s)"))
    for e in dist_events:
        ax.axvline(e, color="tab:red", ls=":", lw=0.8)
    if dist_events:
        handles.append(Line2D([], [], color="tab:red", ls=":", lw=0.8, label="torque kick on the pendulum"))
    return handles


def _legend(ax, handles, **kw):
    ax.legend(handles=handles, loc=kw.pop("loc", "upper right"), ncol=kw.pop("ncol", 1), **kw)


def _figure_legend(fig, handles) -> None:
    """One legend for the whole figure, below the axes, so that it covers no data."""
    fig.legend(handles=handles, loc="outside lower center", ncol=min(3, len(handles)), frameon=False)


def write_figures(res, out_dir: str | Path, scn=None, summary: dict | None = None) -> list[Path]:
    """Figures 4-6 of a run (a :class:`cosim.master.Result`); see :func:`draw_run_figures`."""
    if not len(res["time"]):
        return []
    return draw_run_figures(res.as_dict(), out_dir, scn, summary)


def draw_run_figures(col: dict[str, np.ndarray], out_dir: str | Path, scn=None,
                     summary: dict | None = None) -> list[Path]:
    """Figures like the chapter's 4 (theta and its reference, alpha; degrees), 5 (voltage and its
    moves) and 6 (slacks), with swing-up shaded, the catch (green dashed) and the disturbance
    pulses (red dotted) marked and named in the legends.  ``col``: the recorded columns
    (``time`` first, as in ``result.csv``); returns the files written."""
    out_dir = Path(out_dir)
    t = np.asarray(col["time"], dtype=float)
    if not len(t):
        return []
    col = {c: np.asarray(v, dtype=float) for c, v in col.items()}
    mode = col.get("mode")
    summary = summary or {}
    catch = summary.get("catch_time")
    for c in ANGLE_COLUMNS:  # continuous curve, with the upright position of the catch at 0
        if c in col:
            a = col[c]
            i = int(np.searchsorted(t, catch)) if catch is not None else len(a) - 1
            col[c] = a - 2 * np.pi * np.round(a[min(i, len(a) - 1)] / (2 * np.pi))
    step = float(t[1] - t[0]) if len(t) > 1 else 0.0
    dist_events = event_times(scn, t[-1] + step)[1]
    title = f"{scn.name if scn else 'run'} scenario, {describe_controller(scn)}"  # the second line of a title
    files = []
    with figure_style() as plt:
        if "theta" in col or "alpha" in col:
            files.append(_figure4(plt, t, col, mode, dist_events, catch, title, out_dir / "figure4_angles.png"))
        if "Vm" in col:
            files.append(_figure5(plt, t, col["Vm"], mode, dist_events, catch, summary, title,
                                  out_dir / "figure5_voltage.png"))
        if any(s in col for _, names in SLACK_PANELS for s, _ in names):
            realization = str(_param(scn, "controller", "realization", "output"))
            files.append(_figure6(plt, t, col, mode, dist_events, catch, title, realization,
                                  out_dir / "figure6_slacks.png"))
    return files


def _figure4(plt, t, col, mode, dist_events, catch, title: str, path: Path) -> Path:
    fig, axs = plt.subplots(2, 1, sharex=True, figsize=(WIDTH, 5.2), layout="constrained")
    lines = []
    if "theta" in col:
        lines += axs[0].plot(t, np.degrees(col["theta"]), lw=0.8, label=r"arm angle $\theta$ (measured)")
    if "theta_ref" in col:
        lines += axs[0].plot(t, np.degrees(col["theta_ref"]), "k--", lw=0.8, label=r"set point $\theta_{ref}$")
    axs[0].set_ylabel(r"$\theta$ (deg)")
    note = None
    if "alpha" in col:
        a = np.degrees(col["alpha"])
        lines += axs[1].plot(t, a, lw=0.8, color="tab:orange", label=r"pendulum angle $\alpha$ (measured, 0 upright)")
        if catch is not None:
            after = t >= catch + 0.5
            if np.any(after) and np.max(np.abs(a[after])) < 90:
                lim = max(5.0, float(np.max(np.abs(a[after]))) * 1.15)
                axs[1].set_ylim(-lim, lim)
                if np.any(np.abs(a) > lim):
                    note = f"swing-up and catch beyond the $\\pm${lim:.0f} deg shown"
    axs[1].set_ylabel(r"$\alpha$ (deg)")
    axs[1].set_xlabel("time (s)")
    phases = []
    for ax in axs:
        phases = _phases(ax, t, mode, dist_events, catch)
    if note:
        axs[1].text(0.99, 0.96, note, fontsize=7, transform=axs[1].transAxes, color="0.35", ha="right", va="top")
    _figure_legend(fig, lines + phases)
    axs[0].set_title(f"Figure 4: arm and pendulum angles\n{title}")
    return figstyle.save(fig, path)


def effort_text(steady: dict, run_du_at_limit: int | None = None, moves: int | None = None) -> str | None:
    """The annotation of Figure 5: summary.json's ``steady_balance`` effort figures (the settled
    windows of balance, where the set point has been still a while), and, when given, how many of
    the whole run's moves were at the move limit; None without effort figures."""
    if not steady or steady.get("Vm_std") is None:
        return None
    lines = [f"settled balance ({steady['settled_time']:.1f} s):",
             f"  Vm std {steady['Vm_std']:.3f} V, total variation {steady['Vm_tv_rate']:.1f} V/s"]
    limits = steady.get("limits") or {}
    if steady.get("du_limit_fraction") is not None:
        lines.append(f"  |du| at {limits['du_max']:g} V: {100 * steady['du_limit_fraction']:.1f} % of moves")
    if steady.get("u_limit_fraction") is not None:
        lines.append(f"  Vm at {limits['u_min']:g} or {limits['u_max']:g} V: "
                     f"{100 * steady['u_limit_fraction']:.1f} % of samples")
    if run_du_at_limit is not None and moves and limits.get("du_max") is not None:
        lines.append(f"whole run: |du| at {limits['du_max']:g} V in {run_du_at_limit} of {moves} moves")
    return "\n".join(lines)


def _envelope(t: np.ndarray, x: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(window mid times, min, max) of x over consecutive windows of ``window`` s."""
    n = max(1, int(round(window / (t[1] - t[0])))) if len(t) > 1 else 1
    k = len(x) // n
    if k == 0:
        return t, x, x
    xs = x[: k * n].reshape(k, n)
    mids = t[: k * n].reshape(k, n).mean(axis=1)
    return mids, xs.min(axis=1), xs.max(axis=1)


def _figure5(plt, t, u, mode, dist_events, catch, summary: dict, title: str, path: Path) -> Path:
    """Vm, and the range of its moves du per 0.1 s window with the +-du_max lines; the effort
    figures of the settled windows (and the whole run's count at the limit) boxed."""
    steady = summary.get("steady_balance") or {}
    limits = steady.get("limits") or {}
    fig, axs = plt.subplots(2, 1, sharex=True, figsize=(WIDTH, 5.2), height_ratios=(3, 2), layout="constrained")
    axs[0].plot(t, u, lw=0.6, color="tab:purple", label=r"motor voltage $V_m$")
    axs[0].set_ylabel(r"$V_m$ (V)")
    du = np.diff(u)
    mids, lo, hi = _envelope(t[1:], du, 0.1)
    axs[1].fill_between(mids, lo, hi, color="tab:blue", alpha=0.45, lw=0, step="mid",
                        label=r"range of $\Delta V_m$ in each 0.1 s")
    handles = [axs[1].get_legend_handles_labels()[0][0]]
    at_limit = None
    if limits.get("du_max") is not None:
        dmax = float(limits["du_max"])
        for sign in (1, -1):
            line = axs[1].axhline(sign * dmax, color="tab:red", ls="--", lw=0.8)
        line.set_label(rf"move limit $\pm\Delta u_{{max}}$ = $\pm${dmax:g} V")
        handles.append(line)
        axs[1].set_ylim(-1.35 * dmax, 1.35 * dmax)
        at_limit = int(np.sum(np.abs(du) >= dmax * (1 - 1e-9)))
    axs[1].set_ylabel(r"$\Delta V_m$ per sample (V)")
    axs[1].set_xlabel("time (s)")
    phases = []
    for ax in axs:
        phases = _phases(ax, t, mode, dist_events, catch)
    text = effort_text(steady, at_limit, len(du))
    if text is not None:
        axs[0].text(0.99, 0.97, text, transform=axs[0].transAxes, ha="right", va="top", fontsize=7,
                    bbox={"boxstyle": "round", "fc": "white", "ec": "0.6"})
    _figure_legend(fig, axs[0].get_legend_handles_labels()[0] + handles + phases)
    axs[0].set_title(f"Figure 5: control signal\n{title}")
    return figstyle.save(fig, path)


def _figure6(plt, t, col, mode, dist_events, catch, title: str, realization: str, path: Path) -> Path:
    """The slacks of Problem 1 in one panel per kind: in degrees (deg/s for delta_i) under the
    ``output`` realization (states in output units), in volts under ``residue``."""
    panels = [(label, [(s, name) for s, name in names if s in col]) for label, names in SLACK_PANELS]
    panels = [p for p in panels if p[1]]
    height = 5.2 if len(panels) == 3 else 1.5 * len(panels) + 1.0
    fig, axs = plt.subplots(len(panels), 1, sharex=True, figsize=(WIDTH, height), squeeze=False, layout="constrained")
    volts = realization == "residue"
    phases = []
    for ax, (label, names) in zip(axs[:, 0], panels, strict=True):
        rate = names[0][0] == "delta_i"
        unit = "V" if volts else ("deg/s" if rate else "deg")
        lines = []
        for s, name in names:
            y = col[s] if volts else np.degrees(col[s])
            lines += ax.plot(t, y, lw=0.6, label=name)
        ax.set_ylabel(f"{label} ({unit})")
        phases = _phases(ax, t, mode, dist_events, catch)
        _legend(ax, lines, loc="upper right", ncol=len(lines))
    _figure_legend(fig, phases)
    axs[-1, 0].set_xlabel("time (s)")
    axs[0, 0].set_title(f"Figure 6: slack variables of Problem 1\n{title}")
    return figstyle.save(fig, path)


def replot(run_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Draw Figures 4-6 again from a run's folder, without running anything.

    Parameters
    ----------
    run_dir : str or Path
        The folder ``cosim run --out`` wrote: ``result.csv``, and ``summary.json`` and
        ``scenario.toml`` when there (the catch time, the effort box, the kicks, the title).
    out_dir : str or Path, optional
        Where to write the PNG files; default ``run_dir``.

    Returns
    -------
    list of Path
        ``figure4_angles.png``, ``figure5_voltage.png``, ``figure6_slacks.png``.

    Raises
    ------
    FileNotFoundError
        ``run_dir`` has no ``result.csv``.
    """
    from . import scenario as scenario_mod
    from .results import read_csv

    run_dir = Path(run_dir)
    csv = run_dir / "result.csv"
    if not csv.is_file():
        raise FileNotFoundError(f"{csv}: no result.csv to plot (a run's folder has one)")
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").is_file() else {}
    toml = run_dir / "scenario.toml"
    scn = scenario_mod.load(str(toml)) if toml.is_file() else None
    return draw_run_figures(read_csv(csv), out_dir or run_dir, scn, summary)


def replot_folder(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Redraw the figures of whatever ``folder`` holds: a run (``result.csv``), a sweep
    (``sweep.json``) or a domain study (``domain.json``)."""
    folder = Path(folder)
    if (folder / "result.csv").is_file():
        return replot(folder, out)
    if (folder / "sweep.json").is_file():
        from .sweep.plots import replot as replot_sweep

        return replot_sweep(folder, out)
    if (folder / "domain.json").is_file():
        from .studies.domain_report import replot as replot_domain

        return replot_domain(folder, out)
    raise FileNotFoundError(f"{folder}: no result.csv, sweep.json or domain.json to plot (the folder of a "
                            "`cosim run`, `cosim sweep` or `cosim study domain`)")


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m cosim.figures",
                                 description="draw the figures again from a run's, a sweep's or a domain study's "
                                             "folder, without running anything")
    ap.add_argument("folder", help="the folder `cosim run`, `cosim sweep` or `cosim study domain` wrote (--out)")
    ap.add_argument("--out", help="folder for the PNGs (default: FOLDER)")
    args = ap.parse_args(argv)
    try:
        files = replot_folder(args.folder, args.out)
    except (OSError, ValueError, KeyError) as e:
        print(f"python -m cosim.figures: {e}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(str(p) for p in files))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
