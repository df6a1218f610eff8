"""The chapter's Figure 7 (sensitivity to the control horizon m) on our model, without FMUs.

    python benchmarks/study_figure7.py [--out docs/studies] [--workers N] [--replot]

Every run is ``cosim.closed_loop.simulate`` (the in-process loop): ``PendulumController`` started
in balance mode against ``plant_fmu.model`` (SRV02 + ROTPEN, dt = 2 ms), released at alpha = 3 deg,
the paper scenario's +-20 deg arm square wave (period 10 s) from t = 2 s, 12 s; a run ends when
|alpha| > 45 deg (fell).  Plants: nominal, and ``Mismatch.rig_like`` (4096-count encoders, half a
count of noise).  Controllers, for m = 3..15: ``Tuning()`` (the shipped default), and
``Tuning.paper()`` as printed under each OPOM realization (``ihmpc_fmu.opom.REALIZATIONS``).

The chapter's Figure 7 shows the closed loop for several m and says only: "as the control horizon
increases, the oscillations decrease until the control horizon m = 9.  However, a value greater
than m = 9 makes the closed-loop system go back to having undesired and larger oscillations, thus
jeopardizing the use of energy associated with the control signal".  So the metrics are the
pendulum's oscillation, peak-to-peak and RMS of the measured alpha over the settled windows
(from 1 s on, not within 1.5 s after a set-point change) and max |alpha| with the transients
(from 1 s on), and the control energy sum Vm^2 dt.  Writes ``OUT/figure7.json`` (every figure),
``OUT/figure7.md`` (the tables, generated from the JSON) and ``OUT/figure7.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.opom import REALIZATIONS
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
X0 = (0.0, math.radians(3.0), 0.0, 0.0)
AMPLITUDE, PERIOD, START, DURATION = math.radians(20.0), 10.0, 2.0, 12.0
SETTLE, TRANSIENT, FALL, ARRIVED = 1.0, 1.5, math.radians(45.0), math.radians(1.0)
HORIZONS = tuple(range(3, 16))
PLANTS = {"nominal": None, "rig_like": Mismatch.rig_like(P)}
SETUP = ("SRV02 + ROTPEN, dt 2 ms, in-process loop (cosim.closed_loop.simulate), alpha0 = 3 deg, balance mode, "
         "+-20 deg square wave of period 10 s from t = 2 s, 12 s; fell = |alpha| > 45 deg; settled windows: "
         "from 1 s on, not within 1.5 s after a set-point change; rig_like = 4096-count encoders, half a count "
         "of noise")
CHAPTER = ("Figure 7: as m increases the oscillations decrease until m = 9; beyond m = 9 they are larger again, "
           "and so is the energy of the control signal (no numbers in the text)")


def cases() -> list[tuple[str, str, str, int]]:
    """(tuning, realization, plant, m) of every run."""
    out = [("default", "output", plant, m) for plant in PLANTS for m in HORIZONS]
    out += [("paper", real, plant, m) for real in REALIZATIONS for plant in PLANTS for m in HORIZONS]
    return out


CHANGES = START + 0.5 * PERIOD * np.arange(math.ceil((DURATION - START) / (0.5 * PERIOD)))  # set-point changes, s


def settled(time: np.ndarray) -> np.ndarray:
    """The samples at least SETTLE s in and not within TRANSIENT s after a set-point change."""
    since = time[:, None] - CHANGES[None, :]
    return (time >= SETTLE) & ~np.any((since >= 0.0) & (since < TRANSIENT), axis=1)


def arrival(time: np.ndarray, error: np.ndarray, within: float = ARRIVED) -> float:
    """The longest time from a set-point change until |theta - theta_ref| first drops below ``within``
    (None: not before the next change)."""
    longest = 0.0
    for t0, t1 in zip(CHANGES, [*CHANGES[1:], DURATION], strict=True):
        inside = np.flatnonzero((time >= t0) & (time < t1) & (np.abs(error) < within))
        if not inside.size:
            return None
        longest = max(longest, float(time[inside[0]] - t0))
    return longest


def run(case: tuple[str, str, str, int]) -> dict:
    name, realization, plant, m = case
    base = Tuning() if name == "default" else Tuning.paper()
    controller = PendulumController(P, base.replace(m=m, realization=realization), start_mode=BALANCE)
    r = simulate(P, DURATION, controller=controller, x0=X0, mismatch=PLANTS[plant], stop_angle=FALL,
                 theta_ref=square_wave(AMPLITUDE, PERIOD, start=START))
    t = r["time"]
    fell = len(t) < round(DURATION / controller.dt)
    row = dict(tuning=name, realization=realization, plant=plant, m=m, fell=fell,
               fall_time=round(float(t[-1]), 3) if fell else None)
    if fell:
        return row
    alpha, w = np.degrees(r["alpha"]), settled(t)
    dt = controller.dt
    row.update(alpha_p2p_deg=float(np.ptp(alpha[w])), alpha_rms_deg=float(np.sqrt(np.mean(alpha[w] ** 2))),
               alpha_max_all_deg=float(np.max(np.abs(alpha[t >= SETTLE]))),
               theta_err_rms_deg=float(np.degrees(np.sqrt(np.mean((r["theta"] - r["theta_ref"])[w] ** 2)))),
               arrival_s=arrival(t, r["theta"] - r["theta_ref"]),
               energy=float(np.sum(r["Vm"] ** 2) * dt), du2=float(np.sum(r["du"] ** 2)),
               qp_failures=int(np.count_nonzero(r["qp_status"] != 0)))
    return row


def _select(rows, **keys):
    return [r for r in rows if all(r[k] == v for k, v in keys.items())]


def _fmt(v, digits=3):
    return "" if v is None else f"{v:.{digits}g}"


def markdown(data: dict) -> str:
    rows = data["runs"]
    out = ["# Figure 7 on our model: the control horizon m", "",
           "Generated by `python benchmarks/study_figure7.py` from `figure7.json`; do not edit.", "",
           f"Setup: {data['setup']}.", "", f"The chapter: {data['chapter']}.", "",
           "## `Tuning()` (output realization)", "",
           "| plant | m | alpha p2p settled (deg) | alpha RMS settled (deg) | max \\|alpha\\| (deg) "
           "| theta - ref RMS settled (deg) | arm within 1 deg after (s) | energy (V^2 s) | sum du^2 (V^2) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for plant in PLANTS:
        for r in _select(rows, tuning="default", plant=plant):
            if r["fell"]:
                out.append(f"| {plant} | {r['m']} | fell at {r['fall_time']} s | | | | | | |")
                continue
            out.append(f"| {plant} | {r['m']} | {_fmt(r['alpha_p2p_deg'])} | {_fmt(r['alpha_rms_deg'])} "
                       f"| {_fmt(r['alpha_max_all_deg'])} | {_fmt(r['theta_err_rms_deg'])} "
                       f"| {_fmt(r['arrival_s']) or 'never'} | {_fmt(r['energy'])} "
                       f"| {_fmt(r['du2'])} |")
    out += ["", "## `Tuning.paper()` as printed, under each realization", "",
            "Fall time (s) from the start (alpha0 = 3 deg; the square wave starts at 2 s), or max |alpha| (deg) "
            "if it balanced.", "", "| realization | plant | " + " | ".join(f"m={m}" for m in HORIZONS) + " |",
            "|---|---|" + "---|" * len(HORIZONS)]
    for real in REALIZATIONS:
        for plant in PLANTS:
            cells = [f"{r['fall_time']}" if r["fell"] else f"ok {_fmt(r['alpha_max_all_deg'])}"
                     for r in _select(rows, tuning="paper", realization=real, plant=plant)]
            out.append(f"| {real} | {plant} | " + " | ".join(cells) + " |")
    out += ["", "## Answer", ""] + [f"* {line}" for line in data["answer"]]
    return "\n".join(out) + "\n"


def answer(rows) -> list[str]:
    """The findings, computed from the runs (so that they cannot drift from the tables)."""
    lines = []
    paper = _select(rows, tuning="paper")
    falls = [r["fall_time"] for r in paper if r["fell"]]
    if len(falls) == len(paper):
        lines.append(f"`Tuning.paper()` falls for every m in {HORIZONS[0]}..{HORIZONS[-1]}, on both plants and "
                     f"under every realization ({', '.join(REALIZATIONS)}): fall times {min(falls):.2f}-"
                     f"{max(falls):.2f} s; it balances under none")
    else:
        ok = sorted({(r["realization"], r["plant"], r["m"]) for r in paper if not r["fell"]})
        lines.append(f"`Tuning.paper()` balances in {len(ok)} of {len(paper)} runs: {ok}")
    for plant in PLANTS:
        ok = [r for r in _select(rows, tuning="default", plant=plant) if not r["fell"]]
        if not ok:
            continue
        amax = [r["alpha_max_all_deg"] for r in ok]
        grows = "grows with m at every step" if np.all(np.diff(amax) > 0) else "does not grow monotonically"
        p2p = max(ok, key=lambda r: r["alpha_p2p_deg"])
        energy = min(ok, key=lambda r: r["energy"])
        lines.append(f"`Tuning()`, {plant}: max |alpha| (transients included) {grows} ({amax[0]:.2f} deg at "
                     f"m = {ok[0]['m']}, {amax[-1]:.2f} at m = {ok[-1]['m']}); the settled peak-to-peak is largest at "
                     f"m = {p2p['m']} ({p2p['alpha_p2p_deg']:.2f} deg: the swing that ends the arm's 40 deg travel, "
                     f"which takes it {p2p['arrival_s']:.2f} s to within 1 deg, falls into the window from "
                     f"{TRANSIENT} s on); the energy is least at "
                     f"m = {energy['m']} ({_fmt(energy['energy'])} V^2 s) and {_fmt(ok[-1]['energy'])} at "
                     f"m = {ok[-1]['m']}")
    return lines


def figure(data: dict, path: Path) -> None:
    """figure7.png from figure7.json's runs (``--replot`` redraws it without running)."""
    from matplotlib.lines import Line2D

    from cosim.figstyle import WIDTH, figure_style, save

    rows = data["runs"]
    with figure_style() as plt:
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(WIDTH, 6.6), layout="constrained")
        handles = []
        for plant, color in zip(PLANTS, ("tab:blue", "tab:orange"), strict=True):
            ok = [r for r in _select(rows, tuning="default", plant=plant) if not r["fell"]]
            ms = [r["m"] for r in ok]
            handles += axes[0].plot(ms, [r["alpha_p2p_deg"] for r in ok], "-o", color=color, ms=3.5,
                                    label=rf"Tuning(), {plant}: $\alpha$ peak to peak, settled")
            handles += axes[0].plot(ms, [r["alpha_max_all_deg"] for r in ok], "--s", color=color, ms=3.5, alpha=0.7,
                                    label=rf"Tuning(), {plant}: max $|\alpha|$, transients included")
            axes[1].plot(ms, [r["energy"] for r in ok], "-o", color=color, ms=3.5)
        for ax in axes[:2]:
            ax.axvline(9, color="0.4", ls=":", lw=1.0)
        handles.append(Line2D([], [], color="0.4", ls=":", lw=1.0,
                              label="m = 9: the chapter's least oscillation (qualitative, no numbers)"))
        markers = {("output", "nominal"): ("x", -0.18), ("output", "rig_like"): ("+", -0.06),
                   ("residue", "nominal"): ("1", 0.06), ("residue", "rig_like"): ("2", 0.18)}
        for real in REALIZATIONS:
            for plant in PLANTS:
                rr = [r for r in _select(rows, tuning="paper", realization=real, plant=plant) if r["fell"]]
                marker, dx = markers.get((real, plant), ("o", 0.0))
                if rr:
                    handles += axes[2].plot([r["m"] + dx for r in rr], [r["fall_time"] for r in rr], marker, ms=7,
                                            mew=1.4, ls="", label=f"Tuning.paper(), {real} realization, {plant}: fell")
        start = axes[2].axhline(START, color="0.5", lw=0.8, ls="--", label="the square wave starts")
        handles.append(start)
        axes[0].set_ylabel(r"$\alpha$ (deg)")
        axes[0].set_title("pendulum oscillation with the shipped tuning", loc="left", fontsize=8)
        axes[1].set_ylabel(r"$\sum V_m^2\,\Delta t$ (V$^2$ s)")
        axes[1].set_title("control energy with the shipped tuning", loc="left", fontsize=8)
        axes[2].set_ylabel("fall time (s)")
        axes[2].set_ylim(0, 2 * START)
        axes[2].set_title("the chapter's tuning as printed: when it fell (markers offset around each m)",
                          loc="left", fontsize=8)
        axes[2].set_xlabel("control horizon m (samples of 2 ms)")
        axes[2].set_xticks(sorted({r["m"] for r in rows}))
        fig.suptitle("Figure 7 on our model: sensitivity to the control horizon m (in-process loop, 12 s runs)")
        fig.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False, fontsize=7)
        save(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/studies", help="folder for figure7.json, .md, .png")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--replot", action="store_true", help="redraw figure7.png and figure7.md from OUT/figure7.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        data = json.loads((out / "figure7.json").read_text())
        (out / "figure7.md").write_text(markdown(data))
        figure(data, out / "figure7.png")
        return 0
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        rows = list(pool.map(run, cases()))
    data = dict(setup=SETUP, chapter=CHAPTER, runs=rows, answer=answer(rows))
    (out / "figure7.json").write_text(json.dumps(data, indent=1) + "\n")
    (out / "figure7.md").write_text(markdown(data))
    figure(data, out / "figure7.png")
    print("\n".join(data["answer"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
