"""Closed-loop study of the IHMPC tuning on the nonlinear pendulum (seed Eq. 1), without FMUs.

    python benchmarks/study_tuning.py [--out docs/studies] [--part horizon|slack|mismatch ...] [--workers N]

Every run is ``cosim.closed_loop.simulate``: ``PendulumController`` started in balance mode
against ``plant_fmu.model`` (SRV02 + ROTPEN preset, dt = 2 ms), released at alpha = 3 deg,
+-20 deg arm square wave of period 10 s (``cosim.signals.square_wave``), 20 s; a run ends when
|alpha| > 45 deg (fell).  "Full mismatch" = ``Mismatch.rig_like`` (4096-count encoders, half a
count of noise) + 5e-3 N.m Coulomb friction + 0.1 V dead zone + 1.5 x Beq.

Parts: ``horizon`` (``Tuning.paper()`` and ``Tuning()`` for m = 3, 5, ..., 15, nominal and full
mismatch), ``slack`` (the paper's tuning with S_un, S_i x 10^k), ``mismatch`` (default tuning,
m = 9: the mean arm error under mismatch by component, friction scale, Kalman Qk and weights,
and a run with 20 s half periods).  Writes ``OUT/tuning.json`` (every figure; a part run alone
replaces its own entries), ``OUT/tuning.md`` (the tables, generated from the JSON) and
``OUT/tuning.png``.  docs/controller.md and README.md link to them instead of copying numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

P = PendulumParameters.preset("srv02-rotpen")
X0 = (0.0, math.radians(3.0), 0.0, 0.0)
AMPLITUDE, PERIOD, DURATION = math.radians(20.0), 10.0, 20.0
FALL = math.radians(45.0)
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
#: the default this study was made with (m = 9, R = 1, steps as they are); m = 20: docs/studies/moves.md
DEFAULT_M9 = Tuning(m=9, R=1.0, move_time=0.0)
PARTS = ("horizon", "slack", "mismatch")
SETUP = ("SRV02 + ROTPEN, dt 2 ms, alpha0 = 3 deg, balance mode, +-20 deg square wave of period 10 s, "
         "20 s; fell = |alpha| > 45 deg; full mismatch = Mismatch.rig_like + 5e-3 N.m Coulomb + "
         "0.1 V dead zone + 1.5 x Beq")


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a part; ``keys`` label it in the JSON."""

    part: str
    keys: dict
    tuning: Tuning = field(default_factory=Tuning)
    mismatch: Mismatch | None = None
    period: float = PERIOD
    duration: float = DURATION


def _qk(xs_theta=1e-3, xs_alpha=1e-6, st=1e-3, un=1.0, i=1.0):
    """Diagonal Kalman Qk in the OPOM order [x_s (2), x_st (4), x_un (2), x_i (1)]."""
    return np.diag([xs_theta, xs_alpha, st, st, st, st, un, un, i])


def cases(parts) -> list[Case]:
    out = []
    if "horizon" in parts:
        for name, tun in (("paper", Tuning.paper()), ("default", DEFAULT_M9)):
            for m in range(3, 16, 2):
                for plant, mm in (("nominal", None), ("mismatch", FULL)):
                    out.append(Case("horizon", dict(tuning=name, m=m, plant=plant), tun.replace(m=m), mm))
    if "slack" in parts:
        for k in range(7):
            t = Tuning.paper()
            out.append(Case("slack", dict(scale=10.0**k), t.replace(Sun=t.Sun * 10.0**k, Si=t.Si * 10.0**k)))
    if "mismatch" in parts:
        rig = Mismatch.rig_like(P)
        plants = [("nominal", None), ("quantization + noise", rig), ("+ Coulomb", rig.replace(tau_coulomb=5e-3)),
                  ("+ dead zone", rig.replace(V_deadzone=0.1)),
                  ("Coulomb + dead zone, no quantization or noise", Mismatch(tau_coulomb=5e-3, V_deadzone=0.1)),
                  ("full", FULL)]
        plants += [(f"full, friction x {k:g}", FULL.replace(tau_coulomb=5e-3 * k, V_deadzone=0.1 * k))
                   for k in (0.25, 0.5, 2.0)]
        out += [Case("mismatch", dict(plant=label, tuning="default"), DEFAULT_M9, mm) for label, mm in plants]
        tunings = [("Qk x_s(theta) 1e-5", dict(xs_theta=1e-5)), ("Qk x_s(theta) 1e-1", dict(xs_theta=1e-1)),
                   ("Qk x_st 1e-5", dict(st=1e-5)), ("Qk x_st 1e-1", dict(st=1e-1)), ("Qk x_un 100", dict(un=100.0)),
                   ("Qk x_un 0.3", dict(un=0.3)), ("Qk x_un 0.2", dict(un=0.2)), ("Qk x_un 0.1", dict(un=0.1)),
                   ("Qk x_un 0.01", dict(un=0.01)), ("Qk x_i 0.01", dict(i=0.01)),
                   ("Qk x_un 0.1, x_i 0.1", dict(un=0.1, i=0.1))]
        out += [Case("mismatch", dict(plant="full", tuning=label), Tuning(Qk=_qk(**kw)), FULL) for label, kw in tunings]
        out += [Case("mismatch", dict(plant="full", tuning="Qk I_9 (the chapter's)"), Tuning(Qk=np.eye(9)), FULL),
                Case("mismatch", dict(plant="full", tuning="Qy_theta 10"), Tuning(Qy=np.diag([10.0, 600.0])), FULL),
                Case("mismatch", dict(plant="full", tuning="R 0.03"), Tuning(R=0.03), FULL),
                Case("mismatch", dict(plant="nominal", tuning="Qk x_un 0.1"), Tuning(Qk=_qk(un=0.1)), None),
                Case("mismatch", dict(plant="full", tuning="default", half_period=20.0), DEFAULT_M9, FULL, 40.0, 40.0)]
    return out


def run(case: Case) -> dict:
    """The figures of one run (angles in deg, true plant angles)."""
    ctrl = PendulumController(P, case.tuning, start_mode=BALANCE)
    r = simulate(P, case.duration, controller=ctrl, x0=X0, theta_ref=square_wave(AMPLITUDE, case.period),
                 mismatch=case.mismatch, stop_angle=FALL)
    t, alpha = r["time"], np.degrees(r["alpha_true"])
    err = np.degrees(r["theta_true"] - r["theta_ref"])
    fell = len(t) < round(case.duration / ctrl.dt)
    out = dict(part=case.part, **case.keys, fell=fell, fall_time=float(t[-1] + ctrl.dt) if fell else None)
    if fell:
        return out
    half, tail = case.period / 2.0, t >= t[-1] - 2.0
    ends = [(h + 1) * half for h in range(int(round(t[-1] / half)))]
    out.update(
        alpha_max=float(np.max(np.abs(alpha[t >= 1.0]))),
        # max |theta - ref| over the last 0.25 s of each completed half period
        final_err=[float(np.max(np.abs(err[(t >= e - 0.25) & (t < e - 0.01)]))) for e in ends if e <= t[-1]],
        # mean theta - ref over the last 2 s of each half period (3-5 s after each 40 deg step)
        mean_err=[float(np.mean(err[(t >= e - 2.0) & (t < e)])) for e in ends],
        alpha_std_tail=float(np.std(alpha[tail])),
        u_max=float(np.max(np.abs(r["Vm"]))),
        slack_un_tail=float(np.max(np.abs(np.r_[r["delta_un_1"][tail], r["delta_un_2"][tail]]))),
    )
    if case.period > PERIOD:  # long half periods: the mean error over each 2 s window
        out["window_mean_err"] = [float(np.mean(err[(t >= a) & (t < a + 2.0)])) for a in np.arange(0.0, t[-1], 2.0)]
    return out


# ------------------------------------------------------------------ report
def _rng(values, fmt="{:.2f}"):
    if not values:
        return ""
    lo, hi = min(values), max(values)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}-{fmt.format(hi)}"


def _cells(row) -> str:
    if row["fell"]:
        return f"fell at {row['fall_time']:.2f} s | | |"
    return f"{row['alpha_max']:.2f} | {row['alpha_std_tail']:.2f} | {_rng(row['final_err'])} |"


def report(results: dict) -> str:
    rows = results["runs"]
    lines = ["# Tuning study (generated by `benchmarks/study_tuning.py`: do not edit)", "",
             f"Setup: {results['setup']}.  Angles in deg; \"|alpha| max\" after the first second; "
             "\"alpha std\" over the last 2 s; \"final err\" = max |theta - ref| over the last 0.25 s of each "
             "completed half period (range); \"mean err\" = mean theta - ref over the last 2 s of each half "
             "period (3-5 s after each 40 deg step), the worst half.  Every figure: `tuning.json`; plot: "
             "`tuning.png`.", ""]
    horizon = [r for r in rows if r["part"] == "horizon"]
    if horizon:
        lines += ["## Control horizon m, `Tuning.paper()` and `Tuning()`", "",
                  "| tuning | m | nominal \\|alpha\\| max | alpha std | final err | mismatch \\|alpha\\| max "
                  "| alpha std | final err |", "|---|---|---|---|---|---|---|---|"]
        for name in ("paper", "default"):
            for m in range(3, 16, 2):
                pair = {r["plant"]: r for r in horizon if r["tuning"] == name and r["m"] == m}
                if len(pair) == 2:
                    lines.append(f"| {name} | {m} | {_cells(pair['nominal'])} {_cells(pair['mismatch'])}")
        lines.append("")
    slack = [r for r in rows if r["part"] == "slack"]
    if slack:
        lines += ["## `Tuning.paper()` with S_un and S_i scaled, m = 9, nominal", "",
                  "| scale | \\|alpha\\| max | alpha std | final err |", "|---|---|---|---|"]
        lines += [f"| {r['scale']:g} | {_cells(r)}" for r in slack] + [""]
    mism = [r for r in rows if r["part"] == "mismatch" and "half_period" not in r]
    if mism:
        lines += ["## Mismatch, m = 9", "", "| plant | tuning | mean err (worst half) | alpha std | \\|alpha\\| max |",
                  "|---|---|---|---|---|"]
        for r in mism:
            if r["fell"]:
                lines.append(f"| {r['plant']} | {r['tuning']} | fell at {r['fall_time']:.2f} s | | |")
            else:
                worst = max(r["mean_err"], key=abs)
                lines.append(f"| {r['plant']} | {r['tuning']} | {worst:+.2f} | {r['alpha_std_tail']:.2f} | "
                             f"{r['alpha_max']:.2f} |")
        lines.append("")
    for r in (r for r in rows if "half_period" in r and not r["fell"]):
        w = r["window_mean_err"]
        lines += [f"Full mismatch, {r['half_period']:g} s half periods: mean theta - ref over each 2 s window "
                  f"(deg): {', '.join(f'{e:+.2f}' for e in w)}; from 4 s after each step on within "
                  f"+-{max(abs(e) for k, e in enumerate(w) if k % 10 >= 2):.2f} deg; alpha std over the last "
                  f"2 s {r['alpha_std_tail']:.2f}.", ""]
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    from cosim.figstyle import WIDTH, use_style

    plt = use_style()

    horizon = [r for r in results["runs"] if r["part"] == "horizon"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(WIDTH, 3.4))
    for plant, style in (("nominal", "o-"), ("mismatch", "s--")):
        rs = [r for r in horizon if r["tuning"] == "default" and r["plant"] == plant and not r["fell"]]
        m = [r["m"] for r in rs]
        ax1.plot(m, [r["alpha_max"] for r in rs], style, label=f"Tuning(), {plant}")
        ax2.plot(m, [max(r["final_err"]) for r in rs], style, label=f"Tuning(), {plant}")
    fallen = sorted({r["m"] for r in horizon if r["tuning"] == "paper" and r["fell"]})
    if fallen:  # on the axis: no value to plot, a fall
        ax1.plot(fallen, [0.0] * len(fallen), "rx", clip_on=False, label="Tuning.paper(): fell at this m")
    ax1.set(xlabel="control horizon m (samples)", ylabel=r"max $|\alpha|$ after 1 s (deg)", title="pendulum")
    ax2.set(xlabel="control horizon m (samples)", ylabel="final arm error, worst half period (deg)", title="arm",
            yscale="symlog")
    for ax in (ax1, ax2):
        ax.xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle("IHMPC tuning study, +-20 deg square wave")
    save_figure(fig, (ax1, ax2), path)


def save_figure(fig, axes, path: Path) -> None:
    """Grid and legend on every axis, then write ``fig`` to ``path`` (the project's figure style,
    :mod:`cosim.figstyle`) and close it."""
    from cosim.figstyle import save

    for ax in axes:
        ax.grid(True)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "studies")
    ap.add_argument("--part", action="append", choices=PARTS, help="run only these parts (default: all)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--replot", action="store_true", help="redraw OUT/tuning.png and .md from OUT/tuning.json")
    args = ap.parse_args(argv)
    if args.replot:
        results = json.loads((args.out / "tuning.json").read_text())
        (args.out / "tuning.md").write_text(report(results) + "\n")
        plot(results, args.out / "tuning.png")
        return 0
    parts = tuple(args.part or PARTS)
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        runs = list(pool.map(run, cases(parts)))
    path = args.out / "tuning.json"
    old = json.loads(path.read_text())["runs"] if path.exists() else []
    results = dict(setup=SETUP, runs=[r for r in old if r["part"] not in parts] + runs)
    results["runs"].sort(key=lambda r: PARTS.index(r["part"]))
    args.out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=1) + "\n")
    (args.out / "tuning.md").write_text(report(results) + "\n")
    plot(results, args.out / "tuning.png")
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
