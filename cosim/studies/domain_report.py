"""The files of ``cosim study domain`` (:mod:`.domain`).

``domain.csv``
    One row per point x controller x limits: ``controller``, ``du_max`` (V; empty for a block
    without a move limit), ``u_max`` (V), ``alpha0_deg``, ``alpha_dot0`` (rad/s), ``held`` (0/1),
    ``left_time`` (s, when |alpha| first reached 20 deg), ``end_alpha_deg`` (max |alpha| over the
    last 0.5 s), ``peak_u`` (V), ``first_qp_status``, ``first_qp_failed`` (0/1), ``error``.
``domain.json``
    The settings, the criteria, the areas and the cost of a point per controller (wall time,
    machine dependent).
``domain.md``
    The table of areas (deg x rad/s), rows controller x u limit, columns du limit.
``domain.png``
    The regions at the main limits (|du| <= 1 V, |u| <= 12 V if studied) as outlines, the
    slacked IHMPC's filled and on top, areas in the legend, the points where the hard variant's
    first QP had no solution hatched.
``domain_limits.png``
    The same for every pair of limits: rows u limit, columns du limit, the areas and the grid
    size in each panel's title.

:func:`replot` draws both figures again from ``domain.json`` and ``domain.csv``
(``python -m cosim.studies.domain_report FOLDER``).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from ..sweep.storage import _cell  # the sweep.csv cell format: None empty, bools 0/1
from .domain import ALPHA0_RANGE_DEG, ALPHA_DOT0_RANGE, BLOCKS, END_WINDOW, HOLD_ANGLE, SETTLE_ANGLE, DomainSettings

COLUMNS = ("controller", "du_max", "u_max", "alpha0_deg", "alpha_dot0", "held", "left_time", "end_alpha_deg",
           "peak_u", "first_qp_status", "first_qp_failed", "error")
COLORS = {"ihmpc": "tab:blue", "ihmpc-hard": "tab:red", "lqr": "tab:green", "lqmpc": "tab:purple"}


def table(tasks: list[dict], records: dict[str, dict]) -> list[dict]:
    """The rows of ``domain.csv`` (tasks in order; the points of a task in alpha0 order)."""
    rows = []
    for t in tasks:
        for p in records.get(t["id"], {}).get("points", []):
            end = p["end_alpha"]
            rows.append({"controller": t["controller"], "du_max": t["du_max"], "u_max": t["u_max"],
                         "alpha0_deg": p["alpha0_deg"], "alpha_dot0": t["alpha_dot0"], "held": bool(p["held"]),
                         "left_time": p["left_time"], "end_alpha_deg": None if end is None else math.degrees(end),
                         "peak_u": p["peak_u"], "first_qp_status": p["first_qp_status"],
                         "first_qp_failed": p["first_qp_status"] > 0, "error": p["error"]})
    return rows


def masks(s: DomainSettings, rows: list[dict], controller: str, du, u) -> tuple[np.ndarray, np.ndarray]:
    """(held, first QP failed) on the grid, [alpha_dot0 index, alpha0 index], for one case."""
    n = s.grid_size(du, u)
    a0, ad0 = s.alpha0_deg(n), s.alpha_dot0(n)
    held = np.zeros((n, n), dtype=bool)
    failed = np.zeros_like(held)
    for r in rows:
        if r["controller"] == controller and r["du_max"] == du and r["u_max"] == u:
            j, i = int(np.argmin(np.abs(ad0 - r["alpha_dot0"]))), int(np.argmin(np.abs(a0 - r["alpha0_deg"])))
            held[j, i], failed[j, i] = r["held"], r["first_qp_failed"]
    return held, failed


def areas(s: DomainSettings, rows: list[dict]) -> list[dict]:
    out = []
    for c, du, u in s.cases():
        held, failed = masks(s, rows, c, du, u)
        case = [r for r in rows if r["controller"] == c and r["du_max"] == du and r["u_max"] == u]
        out.append({"controller": c, "label": BLOCKS[c].label, "du_max": du, "u_max": u,
                    "size": held.shape[0], "points": len(case), "held": int(held.sum()),
                    "area": float(held.sum()) * s.cell_area(held.shape[0]),
                    "first_qp_failed": int(failed.sum()), "errors": sum(1 for r in case if r["error"])})
    return out


def _area_of(found: list[dict], c: str, du, u) -> dict:
    rate = BLOCKS[c].rate_limited
    return next(a for a in found if a["controller"] == c and a["u_max"] == u and a["du_max"] == (du if rate else None))


def markdown(s: DomainSettings, found: list[dict]) -> str:
    head = "| controller | \\|u\\| <= (V) | " + " | ".join(f"\\|du\\| <= {du:g} V" for du in s.du_max) + " |"
    sizes = sorted({a["size"] for a in found}, reverse=True)
    grids = " or ".join(f"{n} x {n} (cell {s.cell_area(n):.4g})" for n in sizes)
    lines = [f"Area held, deg x rad/s (held points in brackets; grid {grids}), {s.duration:g} s runs, "
             "estimators started at rest:", "", head, "|---|---|" + "---|" * len(s.du_max)]
    for c in s.controllers:
        for u in s.u_max:
            cells = [_area_of(found, c, du, u) for du in s.du_max]
            note = "" if BLOCKS[c].rate_limited else " (no du limit)"
            lines.append(f"| {BLOCKS[c].label}{note} | {u:g} | "
                         + " | ".join(f"{a['area']:.1f} ({a['held']})" for a in cells) + " |")
    failing = [a for a in found if a["first_qp_failed"]]
    if failing:
        lines += ["", "Points whose first QP had no solution (infeasible or iteration limit):", ""]
        lines += [f"- {a['label']}, |du| <= {a['du_max']:g} V, |u| <= {a['u_max']:g} V: "
                  f"{a['first_qp_failed']} of {a['points']}" for a in failing]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- figures
#: drawing order, bottom first: the headline region (the slacked IHMPC) is drawn last, on top
DRAW_ORDER = ("ihmpc-hard", "lqr", "lqmpc", "ihmpc")
LINESTYLES = {"ihmpc": "-", "ihmpc-hard": "-", "lqr": "--", "lqmpc": "-."}
SHORT = {"ihmpc": "IHMPC", "ihmpc-hard": "hard", "lqr": "LQR", "lqmpc": "LQ-MPC"}


def _padded(mask: np.ndarray):
    """The grid one cell wider on every side, the mask 0 there: a region's edge lies half a cell
    outside its outer points, so a full mask draws the whole rectangle."""
    def wider(v):
        h = v[1] - v[0]
        return np.concatenate([[v[0] - h], v, [v[-1] + h]])
    n = mask.shape[0]
    return wider(DomainSettings.alpha0_deg(n)), wider(DomainSettings.alpha_dot0(n)), np.pad(mask.astype(float), 1)


def _panel(ax, s: DomainSettings, rows, found, du, u, small: bool) -> list:
    """One pair of limits: each controller's region as an outline (the slacked IHMPC's also
    filled, drawn on top), the points where the hard variant's first QP had no solution hatched,
    the +-hold-angle lines; returns the legend handles."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = {}
    order = [c for c in DRAW_ORDER if c in s.controllers] + [c for c in s.controllers if c not in DRAW_ORDER]
    for c in order:
        d = du if BLOCKS[c].rate_limited else None
        held, failed = masks(s, rows, c, d, u)
        a = _area_of(found, c, du, u)
        color = COLORS.get(c, "tab:gray")
        ls = LINESTYLES.get(c, "-")
        lw = 1.8 if c == "ihmpc" else 1.3
        if failed.any():
            x, y, z = _padded(failed)
            ax.contourf(x, y, z, levels=[0.5, 1.5], colors="none", hatches=["//"], zorder=1)
            n = f"{a['first_qp_failed']}/{a['points']}"
            handles[c + ":failed"] = Patch(facecolor="none", edgecolor="0.75", hatch="//",
                                           label=f"{BLOCKS[c].label}: first QP infeasible ({n} points)")
        if held.any():
            x, y, z = _padded(held)
            if c == "ihmpc":
                ax.contourf(x, y, z, levels=[0.5, 1.5], colors=[color], alpha=0.18, zorder=2)
            ax.contour(x, y, z, levels=[0.5], colors=[color], linewidths=lw, linestyles=[ls], zorder=3)
        label = f"{BLOCKS[c].label}: {a['area']:.1f} deg x rad/s held"
        handles[c] = (Patch(facecolor=color, edgecolor=color, alpha=0.35, lw=lw, label=label) if c == "ihmpc"
                      else Line2D([], [], color=color, ls=ls, lw=lw, label=label))
    hold = math.degrees(HOLD_ANGLE)
    for side in (-1, 1):
        ax.axvline(side * hold, color="0.45", linestyle=(0, (4, 3)), linewidth=0.7, zorder=1)
    handles["hold"] = Line2D([], [], color="0.45", ls=(0, (4, 3)), lw=0.7,
                             label=rf"$|\alpha_0|$ = {hold:g} deg: a run that reaches it has fallen")
    ax.set_xlim(*ALPHA0_RANGE_DEG)
    ax.set_ylim(*ALPHA_DOT0_RANGE)
    ax.grid(alpha=0.3)
    keys = [c for c in s.controllers if c in handles] + [k for k in handles if k.endswith(":failed")] + ["hold"]
    return [handles[k] for k in keys]


def _fmt_area(a: float) -> str:
    return f"{a:.0f}" if a >= 10 else f"{a:.1f}"


def draw_figures(out: Path, s: DomainSettings, rows: list[dict], found: list[dict]) -> list[Path]:
    from ..figstyle import WIDTH, figure_style, save

    du, u = s.main()
    paths = []
    with figure_style() as plt:
        fig, ax = plt.subplots(figsize=(WIDTH, 5.4), layout="constrained")
        handles = _panel(ax, s, rows, found, du, u, small=False)
        ax.set_xlabel(r"initial pendulum angle $\alpha_0$ (deg)")
        ax.set_ylabel(r"initial pendulum rate $\dot\alpha_0$ (rad/s)")
        n = s.grid_size(du, u)
        ax.set_title(f"Domain of attraction: caught and held {s.duration:g} s in balance mode\n"
                     f"|du| <= {du:g} V, |u| <= {u:g} V, {n} x {n} initial states, nominal plant")
        fig.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False)
        paths.append(save(fig, out / "domain.png"))

        nr, nc = len(s.u_max), len(s.du_max)
        fig, axes = plt.subplots(nr, nc, figsize=(WIDTH, 2.3 * nr + 1.6), sharex=True, sharey=True, squeeze=False,
                                 layout="constrained")
        for r, uu in enumerate(s.u_max):
            for k, dd in enumerate(s.du_max):
                ax = axes[r, k]
                handles = _panel(ax, s, rows, found, dd, uu, small=True)
                n = s.grid_size(dd, uu)
                held = ", ".join(f"{SHORT.get(c, c)} {_fmt_area(_area_of(found, c, dd, uu)['area'])}"
                                 for c in s.controllers)
                ax.set_title(f"|du| <= {dd:g} V, |u| <= {uu:g} V ({n} x {n})\n{held}", fontsize=6.5)
                ax.set_xticks([-20, 0, 20])
                ax.set_yticks([-5, 0, 5])
                ax.tick_params(labelsize=7)
                if r == nr - 1:
                    ax.set_xlabel(r"$\alpha_0$ (deg)")
                if k == 0:
                    ax.set_ylabel(r"$\dot\alpha_0$ (rad/s)")
        for h in handles:  # the areas are in each panel's title
            h.set_label(h.get_label().split(":")[0] if "held" in h.get_label() else h.get_label().split(" (")[0])
        fig.suptitle("Area held (deg x rad/s, in each panel's title) against the input limits; "
                     "grid points per axis in brackets", fontsize=9)
        fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False, fontsize=7)
        paths.append(save(fig, out / "domain_limits.png"))
    return paths


def replot(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Draw ``domain.png`` and ``domain_limits.png`` again, without running anything.

    Parameters
    ----------
    folder : str or Path
        The folder ``cosim study domain --out`` wrote: ``domain.json`` and ``domain.csv``
        (``docs/studies`` holds the committed study).
    out : str or Path, optional
        Where to write the PNG files; default ``folder``.

    Returns
    -------
    list of Path
        ``domain.png`` and ``domain_limits.png``.
    """
    import json

    folder = Path(folder)
    meta = json.loads((folder / "domain.json").read_text())
    st = meta["settings"]
    s = DomainSettings(size=st["size"], du_max=tuple(st["du_max"]), u_max=tuple(st["u_max"]),
                       controllers=tuple(st["controllers"]), duration=st["duration"], limits_size=st.get("limits_size"))
    rows = read_table(folder / "domain.csv")
    return draw_figures(Path(out or folder), s, rows, areas(s, rows))


def read_table(path: str | Path) -> list[dict]:
    """``domain.csv`` back as the rows of :func:`table`."""
    def num(v):
        return None if v == "" else float(v)

    with open(path, newline="") as f:
        return [{"controller": r["controller"], "du_max": num(r["du_max"]), "u_max": float(r["u_max"]),
                 "alpha0_deg": float(r["alpha0_deg"]), "alpha_dot0": float(r["alpha_dot0"]),
                 "held": r["held"] == "1", "left_time": num(r["left_time"]), "end_alpha_deg": num(r["end_alpha_deg"]),
                 "peak_u": num(r["peak_u"]), "first_qp_status": int(float(r["first_qp_status"])),
                 "first_qp_failed": r["first_qp_failed"] == "1", "error": r["error"] or None}
                for r in csv.DictReader(f)]


# ---------------------------------------------------------------- all files
def _cost(tasks: list[dict], records: dict[str, dict]) -> dict:
    """Mean wall time of a point, and of a held point (a whole run), per controller: s."""
    cost = {}
    for c in dict.fromkeys(t["controller"] for t in tasks):
        pts = [p for t in tasks if t["controller"] == c for p in records.get(t["id"], {}).get("points", [])]
        held = [p["wall_time"] for p in pts if p["held"]]
        cost[c] = {"point_s": float(np.mean([p["wall_time"] for p in pts])) if pts else None,
                   "held_point_s": float(np.mean(held)) if held else None, "points": len(pts)}
    return cost


def write(out: Path, s: DomainSettings, tasks: list[dict], records: dict[str, dict], *, figures: bool = True,
          wall_time: float | None = None) -> tuple[list[dict], list[Path]]:
    """Write every file of the study into ``out``; returns (areas, files written)."""
    from dataclasses import asdict

    from ..sweep.storage import write_json

    rows = table(tasks, records)
    part = out / "domain.csv.part"
    with open(part, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows([_cell(r[c]) for c in COLUMNS] for r in rows)
    os.replace(part, out / "domain.csv")
    found = areas(s, rows)
    (out / "domain.md").write_text(markdown(s, found))
    files = [out / "domain.csv", out / "domain.md", out / "domain.json"]
    if figures and rows:
        files += draw_figures(out, s, rows, found)
    write_json(out / "domain.json", {
        "settings": asdict(s), "plant": "srv02-rotpen, nominal (no mismatch, no noise)",
        "alpha0_deg": list(ALPHA0_RANGE_DEG), "alpha_dot0": list(ALPHA_DOT0_RANGE),
        "criteria": {"hold_angle_deg": math.degrees(HOLD_ANGLE), "settle_angle_deg": math.degrees(SETTLE_ANGLE),
                     "end_window_s": END_WINDOW},
        "areas": found, "cost": _cost(tasks, records),
        "tasks": len(tasks), "tasks_infra": sum(1 for r in records.values() if r.get("infra")),
        "wall_time_s": wall_time, "files": [p.name for p in files]})
    return found, files


if __name__ == "__main__":
    import sys

    print("wrote " + ", ".join(str(p) for p in replot(sys.argv[1] if len(sys.argv) > 1 else "docs/studies",
                                                      sys.argv[2] if len(sys.argv) > 2 else None)))
