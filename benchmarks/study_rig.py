"""Rig-grade study of the IHMPC: the arm's creep under friction and the voltage chatter.

    python benchmarks/study_rig.py [--out docs/studies] [--workers N] [--report]

Every run is ``cosim.closed_loop.simulate`` with ``PendulumController`` in balance mode against
``plant_fmu.model`` (SRV02 + ROTPEN preset, dt = 2 ms).

* The issue's test: start at alpha = 0.05 rad, from t = 1 s a +-20 deg square wave on theta with a
  5 s period, 20 s.  Figures: max |alpha| after 1 s, theta IAE (deg s), and the arm error at the
  end of each completed level (``cosim.metrics.level_end_errors``: mean |theta - ref| over its
  last 0.1 s; the level cut off by the run's end is left out).  Plants: nominal, and "full"
  (``FULL`` of ``benchmarks/study_tuning.py``) with noise seeds 0, 1, 2 (the worst is reported).
* The balance window: start at alpha = 0.05 rad, ``Mismatch.rig_like`` (noise seed 1, as in
  ``cosim run paper``), theta_ref = 0, 10 s; over 5-10 s: Vm std, the fraction of samples with
  |du| at its limit (>= 0.999 du_max) and with |u| at its limit, and the alpha std.

Each experiment of the diagnosis is one ``Variant`` (a ``Tuning``); writes ``OUT/rig_grade.json``
(every figure), ``OUT/rig_grade.md`` (the tables, generated from the JSON) and ``OUT/rig_grade.png``
(the arm on the full plant, before and after).  The LQ-MPC + KF figures are the issue's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE
from plant_fmu.model import Mismatch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_tuning import FULL, P, save_figure  # noqa: E402

X0 = (0.0, 0.05, 0.0, 0.0)
AMPLITUDE, PERIOD, START, DURATION = math.radians(20.0), 5.0, 1.0, 20.0
BALANCE_DURATION, BALANCE_FROM = 10.0, 5.0
RIG = Mismatch.rig_like(P, noise_seed=1)
SEEDS = (0, 1, 2)
FALL = math.radians(45.0)
#: the practitioner's peer, a condensed LQ-MPC + steady-state Kalman filter (the baselines' table)
PEER = {"nominal": dict(alpha_max=1.89, iae=360.0, level_end=(0.07, 0.60)),
        "full": dict(alpha_max=1.95, iae=358.0, level_end=(0.3, 0.8))}
#: this study was made at m = 9 with steps as they are (the default then); docs/studies/moves.md has m = 20
AFTER = Tuning(m=9, R=1.0, move_time=0.0)
BEFORE = AFTER.replace(R=0.098, Qd=0.0)  # the shipped default before this study
SETUP = ("SRV02 + ROTPEN, dt 2 ms, balance mode from alpha = 0.05 rad; issue test: +-20 deg square wave "
         "on theta, period 5 s from t = 1 s, 20 s; full = Mismatch.rig_like + 5e-3 N.m Coulomb + 0.1 V dead "
         "zone + 1.5 x Beq, noise seeds 0-2 (worst); balance: Mismatch.rig_like (seed 1), theta_ref = 0, "
         "figures over 5-10 s")


def _qk(xs_theta=1e-3, xs_alpha=1e-6, st=1e-3, un=1.0, i=1.0):
    """Diagonal Kalman Qk in the OPOM order [x_s (2), x_st (4), x_un (2), x_i (1)]."""
    return np.diag([xs_theta, xs_alpha, st, st, st, st, un, un, i])


@dataclass(frozen=True)
class Variant:
    """One experiment: a label, the group it answers and its tuning."""

    group: str
    label: str
    tuning: Tuning


def variants() -> list[Variant]:
    b = BEFORE
    quant = (2 * math.pi / 4096) ** 2 / 12 + (0.5 * 2 * math.pi / 4096) ** 2  # count^2 / 12 + noise^2
    out = [Variant("baseline", "before (R 0.098, Qd 0)", b), Variant("baseline", "after: Tuning()", AFTER)]
    out += [Variant("estimator", f"Rk {k}", b.replace(Rk=v * np.eye(2)))
            for k, v in (("7.8e-7 (count^2/12 + noise^2)", quant), ("x 100", 2.4e-4))]
    out += [Variant("estimator", "Qk x_un 1e-2", b.replace(Qk=_qk(un=1e-2))),
            Variant("estimator", "Qk I_9 (the chapter's)", b.replace(Qk=np.eye(9)))]
    out += [Variant("move weight", f"R {r:g}", b.replace(R=r)) for r in (0.3, 1.0, 3.0)]
    out += [Variant("move weight", "R 1, Sy_theta 1e4", b.replace(R=1.0, Sy=np.diag([1e4, 1e4])))]
    out += [Variant("input noise", f"R 1, Qd {q:g}", b.replace(R=1.0, Qd=q)) for q in (1e2, 1e3, 1e5)]
    out += [Variant("input noise", f"R {r:g}, Qd 1e4", b.replace(R=r, Qd=1e4)) for r in (0.098, 0.5)]
    return out


def issue_run(tuning: Tuning, mismatch: Mismatch | None) -> dict:
    """The issue's test: figures in deg and deg s (true plant angles)."""
    ctrl = PendulumController(P, tuning, start_mode=BALANCE)
    r = simulate(P, DURATION, controller=ctrl, x0=X0, theta_ref=square_wave(AMPLITUDE, PERIOD, start=START),
                 mismatch=mismatch, stop_angle=FALL)
    t = r["time"]
    if len(t) < round(DURATION / ctrl.dt):
        return dict(fell=float(t[-1] + ctrl.dt))
    err = r["theta_true"] - r["theta_ref"]
    ends = level_end_errors(t, r["theta_true"], r["theta_ref"], start=START)[:-1]  # the last level is cut off
    return dict(fell=None, alpha_max=float(np.degrees(np.max(np.abs(r["alpha_true"][t >= START])))),
                iae=float(np.degrees(np.sum(np.abs(err)) * ctrl.dt)), level_end=np.degrees(ends).tolist())


def balance_run(tuning: Tuning) -> dict:
    """Effort in steady balance on the rig-like plant over BALANCE_FROM .. BALANCE_DURATION s."""
    ctrl = PendulumController(P, tuning, start_mode=BALANCE)
    r = simulate(P, BALANCE_DURATION, controller=ctrl, x0=X0, mismatch=RIG, stop_angle=FALL)
    t = r["time"]
    if len(t) < round(BALANCE_DURATION / ctrl.dt):
        return dict(fell=float(t[-1] + ctrl.dt))
    w = t >= BALANCE_FROM
    du_max, u_max = float(tuning.du_max[0]), float(tuning.u_max[0])
    return dict(fell=None, vm_std=float(np.std(r["Vm"][w])), vm_p2p=float(np.ptp(r["Vm"][w])),
                du_at_limit=float(np.mean(np.abs(r["du"][w]) >= 0.999 * du_max)),
                u_at_limit=float(np.mean(np.abs(r["Vm"][w]) >= 0.999 * u_max)),
                alpha_std=float(np.degrees(np.std(r["alpha_true"][w]))))


def paper_runs(fmu_dir: Path) -> dict:
    """``cosim run paper`` (native controller FMU) before and after: the steady balance 5-10 s and the summary."""
    from cosim import api

    out = {}
    for label, overrides in (("before", ["controller.R=0.098", "controller.Qd=0"]), ("after", [])):
        result, summary = api.run("paper", overrides=overrides, fmu_dir=fmu_dir, figures=False)
        t, vm = result["time"], result["Vm"]
        du = np.diff(vm, prepend=0.0)
        w = (t >= BALANCE_FROM) & (t < 10.0)
        m = summary["metrics"]
        e = np.degrees(np.abs(result["theta_true"] - result["theta_ref"]))
        out[label] = dict(vm_std=float(np.std(vm[w])), vm_p2p=float(np.ptp(vm[w])),
                          du_at_limit=float(np.mean(np.abs(du[w]) >= 0.999)),
                          u_at_limit=float(np.mean(np.abs(vm[w]) >= 0.999 * 12.0)),
                          alpha_std=float(np.degrees(np.std(result["alpha_true"][w]))),
                          catch_time=m["catch_time"], alpha_tracking=summary["alpha_true_tracking"]["abs_max_deg"],
                          alpha_kicks=summary["alpha_true_disturbed"]["abs_max_deg"],
                          u_max_balance=m["u_max"], qp_failures=m["qp_failures"],
                          final_error_max=max(sp["final_error_deg"] for sp in summary["setpoints"]),
                          iae_kicks=float(np.sum(e[t >= 30.0]) * 0.002),
                          arm_kick_max=float(np.max(e[t >= 34.0])))
    return out


def worst(runs: list[dict]) -> dict:
    """The worst figures over the noise seeds (a fall wins)."""
    fallen = [r for r in runs if r["fell"] is not None]
    if fallen:
        return fallen[0]
    ends = [e for r in runs for e in r["level_end"]]
    return dict(fell=None, alpha_max=max(r["alpha_max"] for r in runs), iae=max(r["iae"] for r in runs),
                level_end=[min(ends), max(ends)])


def evaluate(v: Variant) -> dict:
    nominal = issue_run(v.tuning, None)
    if nominal["fell"] is None:
        nominal["level_end"] = [min(nominal["level_end"]), max(nominal["level_end"])]
    full = worst([issue_run(v.tuning, FULL.replace(noise_seed=s)) for s in SEEDS])
    return dict(group=v.group, label=v.label, nominal=nominal, full=full, balance=balance_run(v.tuning))


# ------------------------------------------------------------------ report
FINDINGS = """\
## What causes what

* **The arm's "limit cycle" on the full plant is a creep, not an oscillation.**  After each 40 deg
  step the IHMPC moves the arm at an almost constant speed with about 0.3-0.5 V; the 0.1 V dead zone
  and the Coulomb friction take a quarter or more of that voltage, so the arm is still on its way
  when the level ends (the plot: the "before" error is still shrinking at each level's end).  The
  dead zone alone explains most of it (measured while diagnosing: theta IAE 444 deg s with only the
  dead zone, 358 with only Coulomb friction, 335 with only 1.5 x Beq, 328 nominal).
* **The estimator saw the missing voltage seconds late.**  The chapter's Kalman filter has process
  noise on the OPOM states only (Qk); a voltage the plant does not get enters the OPOM through B, a
  direction Qk barely covers, so the filter keeps predicting the motion that the full voltage would
  give and the controller pushes too little for too long.  Neither Rk (matched to the count size or
  100 x larger) nor any diagonal Qk fixed it (the "estimator" rows), and neither did the weights
  (the "move weight" rows).  Process noise on the input, Qd (the filter's model adds B Qd B' to
  Qk), does: the "input noise" rows, monotone in Qd, nominal unchanged.
* **The chatter is the move weight, not the estimator.**  With R = 0.098 one encoder count on alpha
  moves the input by most of du_max: in balance |du| sits at its 1 V limit in 15 % of the samples.
  Rk x 100 leaves it unchanged (the filter's gain on alpha is set by Qk(x_un) = 1, not Rk), and a
  slower filter (Qk x_un 1e-2) doubles it; R = 1 removes it (Vm std 5 x smaller, |du| never at its
  limit) and leaves the nominal figures within the issue's bounds.  R >= 2 costs arm accuracy.

## The change

`Tuning()`: R = 1 (was the chapter's 0.098) and Qd = 1e4 V^2 (new field; `Tuning.paper()` has 0,
the chapter's filter).  Both are design data: the native runtime reads the Kalman matrices and the
QP from the design file, no C changed, and the native FMU still replays the Python controller bit
for bit.  Qd is an FMU parameter (`Qd`, structural in the native FMU).

What it costs: the filter also explains the torque kicks on the pendulum as a voltage error, so in
`cosim run paper` the arm swings further after each kick and returns more slowly (the last table:
arm IAE from 30 s, arm max after the kicks), while alpha's peak with the kicks is lower.  The
issue's targets do not cover kicks; `--set controller.Qd=0` restores the old kick response with
R = 1's quiet voltage.
"""


def targets(results: dict) -> list[str]:
    """The issue's targets, before and after."""
    runs = {r["label"]: r for r in results["runs"]}
    before, after = runs["before (R 0.098, Qd 0)"], runs["after: Tuning()"]
    peer, paper = results["peer"], results["paper"]
    rows = ["## Targets (rig grade)", "", "| case | target | before | after | met |", "|---|---|---|---|---|"]

    def row(case, target, b, a, ok):
        rows.append(f"| {case} | {target} | {b} | {a} | {'yes' if ok else 'no'} |")

    fb, fa = before["full"], after["full"]
    row("full", f"max \\|alpha\\| <= LQ-MPC's {peer['full']['alpha_max']:.2f} deg", f"{fb['alpha_max']:.2f}",
        f"{fa['alpha_max']:.2f}", fa["alpha_max"] <= peer["full"]["alpha_max"])
    row("full", f"theta IAE <= LQ-MPC's {peer['full']['iae']:.0f} deg s", f"{fb['iae']:.0f}", f"{fa['iae']:.0f}",
        fa["iae"] <= peer["full"]["iae"])
    row("full", f"arm error at level end < LQ-MPC's {_rng(peer['full']['level_end'])} deg",
        _rng(fb["level_end"], "{:.3f}"), _rng(fa["level_end"], "{:.3f}"),
        fa["level_end"][1] < peer["full"]["level_end"][0])
    pb, pa = paper["before"], paper["after"]
    row("paper, 5-10 s", "Vm std <= 0.3 V", f"{pb['vm_std']:.2f}", f"{pa['vm_std']:.2f}", pa["vm_std"] <= 0.3)
    row("paper, 5-10 s", "\\|du\\| at its limit in <= 1 % of the samples", f"{100 * pb['du_at_limit']:.1f} %",
        f"{100 * pa['du_at_limit']:.1f} %", pa["du_at_limit"] <= 0.01)
    row("paper, tracking", "\\|alpha\\| <= 2 deg", f"{pb['alpha_tracking']:.2f}", f"{pa['alpha_tracking']:.2f}",
        pa["alpha_tracking"] <= 2.0)
    nb, na = before["nominal"], after["nominal"]
    row("nominal", "max \\|alpha\\| <= 1.71 deg", f"{nb['alpha_max']:.2f}", f"{na['alpha_max']:.2f}",
        na["alpha_max"] <= 1.71)
    row("nominal", "arm error at level end no worse than before (<= 0.02 deg as the issue rounds it)",
        _rng(nb["level_end"], "{:.3f}"), _rng(na["level_end"], "{:.3f}"), na["level_end"][1] <= nb["level_end"][1])
    return rows + [""]


def _rng(pair, fmt="{:.2f}"):
    lo, hi = (fmt.format(v) for v in pair)
    return lo if lo == hi else f"{lo}-{hi}"


def _issue_cells(r: dict) -> str:
    if r["fell"] is not None:
        return f"fell at {r['fell']:.2f} s | | |"
    return f"{r['alpha_max']:.2f} | {r['iae']:.0f} | {_rng(r['level_end'], '{:.3f}')} |"


def _balance_cells(b: dict) -> str:
    if b["fell"] is not None:
        return f"fell at {b['fell']:.2f} s | | | |"
    return f"{b['vm_std']:.3f} | {100 * b['du_at_limit']:.1f} | {100 * b['u_at_limit']:.1f} | {b['alpha_std']:.3f} |"


def report(results: dict) -> str:
    lines = ["# Rig-grade study (generated by `benchmarks/study_rig.py`: do not edit)", "",
             f"Setup: {results['setup']}.  Angles in deg, IAE in deg s; \"level end\" = arm error at the end "
             "of each completed level (range); \"|du| lim\" and \"|u| lim\" = % of the samples at the limit.  "
             "Every figure: `rig_grade.json`; plot: `rig_grade.png`.", ""]
    lines += targets(results) + FINDINGS.splitlines() + ["", "## Every experiment", "",
             "| group | variant | nominal \\|alpha\\| max | IAE | level end | full \\|alpha\\| max | IAE | level end "
             "| balance Vm std (V) | \\|du\\| lim | \\|u\\| lim | alpha std |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    peer = results["peer"]
    nom, full = peer["nominal"], peer["full"]
    lines.append(f"| issue | LQ-MPC + KF (the issue's) | {nom['alpha_max']:.2f} | {nom['iae']:.0f} | "
                 f"{_rng(nom['level_end'])} | {full['alpha_max']:.2f} | {full['iae']:.0f} | {_rng(full['level_end'])} "
                 "| | | | |")
    for r in results["runs"]:
        lines.append(f"| {r['group']} | {r['label']} | {_issue_cells(r['nominal'])} {_issue_cells(r['full'])} "
                     f"{_balance_cells(r['balance'])}")
    lines += ["", "`cosim run paper` (native controller FMU; before = `--set controller.R=0.098 "
              "--set controller.Qd=0`): steady balance 5-10 s and the summary.", "",
              "| | Vm std (V) | Vm p2p (V) | \\|du\\| lim % | \\|u\\| lim % | alpha std | catch (s) "
              "| \\|alpha\\| tracking | \\|alpha\\| kicks | \\|u\\| max | worst set point error "
              "| arm IAE from 30 s (deg s) | arm max after kicks |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in results["paper"].items():
        lines.append(f"| {label} | {r['vm_std']:.3f} | {r['vm_p2p']:.2f} | {100 * r['du_at_limit']:.1f} | "
                     f"{100 * r['u_at_limit']:.1f} | {r['alpha_std']:.3f} | {r['catch_time']:.2f} | "
                     f"{r['alpha_tracking']:.2f} | {r['alpha_kicks']:.2f} | {r['u_max_balance']:.2f} | "
                     f"{r['final_error_max']:.2f} | {r['iae_kicks']:.0f} | {r['arm_kick_max']:.1f} |")
    return "\n".join(lines)


def plot(path: Path) -> None:
    from cosim.figstyle import WIDTH, use_style

    plt = use_style()

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(WIDTH, 4.8), sharex=True)
    for label, tuning in (("before (R 0.098, Qd 0)", BEFORE), ("Tuning()", AFTER)):
        ctrl = PendulumController(P, tuning, start_mode=BALANCE)
        r = simulate(P, DURATION, controller=ctrl, x0=X0, theta_ref=square_wave(AMPLITUDE, PERIOD, start=START),
                     mismatch=FULL)
        ax1.plot(r["time"], np.degrees(r["theta_true"] - r["theta_ref"]), lw=0.8, label=label)
        ax2.plot(r["time"], r["Vm"], lw=0.5, label=label)
    ax1.set(ylabel=r"$\theta - \theta_{ref}$ (deg)", ylim=(-8, 8),
            title="full mismatch, +-20 deg square wave of 5 s period")
    ax2.set(xlabel="time (s)", ylabel=r"$V_m$ (V)", ylim=(-3, 3))
    save_figure(fig, (ax1, ax2), path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "studies")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report", action="store_true", help="only rewrite OUT/rig_grade.md from OUT/rig_grade.json")
    ap.add_argument("--replot", action="store_true",
                    help="redraw OUT/rig_grade.png (its two runs, seconds) and OUT/rig_grade.md from the JSON")
    args = ap.parse_args(argv)
    if args.report or args.replot:
        (args.out / "rig_grade.md").write_text(report(json.loads((args.out / "rig_grade.json").read_text())) + "\n")
        if args.replot:
            plot(args.out / "rig_grade.png")
        return 0
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        runs = list(pool.map(evaluate, variants()))
    with tempfile.TemporaryDirectory() as fmu_dir:
        paper = paper_runs(Path(fmu_dir))
    results = dict(setup=SETUP, peer=PEER, runs=runs, paper=paper)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "rig_grade.json").write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "rig_grade.md").write_text(report(results) + "\n")
    plot(args.out / "rig_grade.png")
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
