"""Big moves, arm travel and a tuning per rig: the IHMPC before and after, beside the project's LQ-MPC.

    python benchmarks/study_moves.py [--out docs/studies] [--workers N] [--report]

Every run is ``cosim.closed_loop.simulate`` (Python controller, nonlinear plant, dt = 2 ms, balance
mode from alpha = 0.05 rad unless said).  "before" is the shipped ``Tuning()`` before this study
(m = 9, R = 1, set-point steps as they are, no travel limit), "after" the shipped one now
(``Tuning.preset`` of the rig), "lqmpc" the project's LQ-MPC + Kalman filter (``ihmpc_fmu.lqmpc``)
with the same limits.

* Square waves +-20, +-45, +-60 deg on theta, period 5 s (2.5 s levels) from t = 1 s, 20 s, full
  mismatch (``FULL`` of ``benchmarks/study_tuning.py``, noise seeds 0-2, the worst): theta IAE
  (deg s), the arm error at the end of each completed level (``cosim.metrics.level_end_errors``),
  max |alpha| after 1 s, max |Vm|.
* Single steps of 90 and 120 deg at t = 1 s (full mismatch, seed 0; "after" without the SRV02's
  90 deg travel limit, which would clamp the 120 deg set point): the time from the step until the
  arm stays within 5 deg of the set point.
* 20 ms torque pulses on the pendulum while balancing at theta_ref = 0 (full mismatch, seed 0, 5 s):
  max |theta| and whether it stays up, for theta_max = 60 deg and without a travel limit.
* QUBE-Servo 2 (``Mismatch.rig_like`` of its 2048-count encoders + 2e-3 N.m Coulomb + 0.05 V dead
  zone): +-20 deg square wave as above; after 5 s the share of samples with |du| at its 1 V limit and
  the Vm std over the settled part of each level (its last second), the arm error at each level's end.

Writes ``OUT/moves.json`` (every figure), ``OUT/moves.md`` (tables from the JSON) and ``OUT/moves.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu import Tuning
from ihmpc_fmu.blocks import balance_law
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_tuning import FULL, P, save_figure  # noqa: E402

QUBE = PendulumParameters.preset("qube-servo2")
QUBE_RIG = Mismatch.rig_like(QUBE).replace(tau_coulomb=2e-3, V_deadzone=0.05)
BEFORE = Tuning(m=9, R=1.0, move_time=0.0)  # the shipped default before this study
X0 = (0.0, 0.05, 0.0, 0.0)
PERIOD, START, DURATION = 5.0, 1.0, 20.0
SEEDS = (0, 1, 2)
AMPLITUDES = (20, 45, 60)
STEPS = (90, 120)
PULSES = (0.3, 0.5, 0.8, 1.0, 1.2, 1.5)
PULSE_LIMITS = {"theta_max 60 deg": math.radians(60.0), "no limit": math.inf}
FALL = math.radians(45.0)
SETUP = ("SRV02 + ROTPEN (QUBE-Servo 2 where said), dt 2 ms, Python controller on the nonlinear plant, balance "
         "mode from alpha = 0.05 rad; full mismatch = Mismatch.rig_like + 5e-3 N.m Coulomb + 0.1 V dead zone + "
         "1.5 x Beq (noise seeds 0-2, the worst); square waves of period 5 s from t = 1 s, 20 s; before = m 9, "
         "R 1, steps as they are; after = Tuning.preset(rig); lqmpc = the project's LQ-MPC + KF, same limits")


def controller(name: str, params=P, tuning: Tuning | None = None):
    t = tuning if tuning is not None else Tuning.preset(params.name)
    if name == "before":
        t = BEFORE  # 12 V on every rig, as it was
    law = balance_law("lqmpc", params, t) if name == "lqmpc" else None
    return PendulumController(params, t, start_mode=BALANCE, balance=law)


def wave_run(name: str, amplitude: float, seed: int, params=P, mismatch=FULL) -> dict:
    ctrl = controller(name, params)
    r = simulate(params, DURATION, controller=ctrl, x0=X0, mismatch=mismatch.replace(noise_seed=seed),
                 theta_ref=square_wave(math.radians(amplitude), PERIOD, start=START), stop_angle=FALL)
    t = r["time"]
    if len(t) < round(DURATION / ctrl.dt):
        return dict(fell=float(t[-1]))
    ends = np.degrees(level_end_errors(t, r["theta_true"], r["theta_ref"], start=START)[:-1])
    out = dict(fell=None, iae=float(np.degrees(np.sum(np.abs(r["theta_true"] - r["theta_ref"])) * ctrl.dt)),
               level_end=[float(ends.min()), float(ends.max())], ends=ends.tolist(),
               alpha_max=float(np.degrees(np.max(np.abs(r["alpha_true"][t >= START])))),
               vm_max=float(np.max(np.abs(r["Vm"][t >= START]))))
    w = t >= 5.0
    settled = w & (((t - START) % (PERIOD / 2)) >= PERIOD / 2 - 1.0)
    du_max = float(ctrl.tuning.du_max[0])
    out.update(du_at_limit=float(np.mean(np.abs(r["du"][w]) >= 0.999 * du_max)),
               vm_std_settled=float(np.std(r["Vm"][settled])))
    if params is P and amplitude == 60 and seed == 0:
        k = slice(0, int(11.0 / ctrl.dt))
        out["trace"] = dict(t=t[k][::10].tolist(), theta=np.degrees(r["theta_true"][k][::10]).tolist(),
                            ref=np.degrees(r["theta_ref"][k][::10]).tolist())
    return out


def step_run(name: str, degrees: float) -> dict:
    # without the SRV02's 90 deg travel limit: a 120 deg set point would be clamped to it
    ctrl = controller(name, tuning=Tuning.preset("srv02-rotpen").replace(theta_max=math.inf))
    goal = math.radians(degrees)
    r = simulate(P, 8.0, controller=ctrl, x0=X0, mismatch=FULL, theta_ref=lambda t: goal if t >= START else 0.0,
                 stop_angle=FALL)
    t = r["time"]
    if len(t) < round(8.0 / ctrl.dt):
        return dict(fell=float(t[-1]))
    far = np.flatnonzero((t >= START) & (np.abs(r["theta_true"] - goal) > math.radians(5.0)))
    return dict(fell=None, time_to_5deg=float(t[far[-1]] + ctrl.dt - START) if far.size else 0.0,
                vm_max=float(np.max(np.abs(r["Vm"][t >= START]))))


def pulse_run(theta_max: float, size: float) -> dict:
    ctrl = PendulumController(P, Tuning.preset("srv02-rotpen").replace(theta_max=theta_max), start_mode=BALANCE)
    r = simulate(P, 5.0, controller=ctrl, x0=(0.0, 0.0, 0.0, 0.0), mismatch=FULL, stop_angle=FALL,
                 tau_d=lambda t: size if 1.0 <= t < 1.02 - 1e-9 else 0.0)
    t = r["time"]
    return dict(fell=bool(len(t) < round(5.0 / ctrl.dt)), theta_max=float(np.degrees(np.max(np.abs(r["theta_true"])))),
                alpha_max=float(np.degrees(np.max(np.abs(r["alpha_true"])))),
                theta_end=float(np.degrees(r["theta_true"][-1])))


def _task(task):
    kind, args = task
    if kind == "wave":
        return task, wave_run(*args)
    if kind == "qube":
        return task, wave_run(args[0], 20, args[1], params=QUBE, mismatch=QUBE_RIG)
    if kind == "step":
        return task, step_run(*args)
    return task, pulse_run(PULSE_LIMITS[args[0]], args[1])


def tasks() -> list:
    out = [("wave", (n, a, s)) for n in ("before", "after", "lqmpc") for a in AMPLITUDES for s in SEEDS]
    out += [("qube", (n, s)) for n in ("before", "after", "lqmpc") for s in (0,)]
    out += [("step", (n, d)) for n in ("before", "after", "lqmpc") for d in STEPS]
    out += [("pulse", (k, s)) for k in PULSE_LIMITS for s in PULSES]
    return out


def worst(runs: list[dict]) -> dict:
    fallen = [r for r in runs if r["fell"] is not None]
    if fallen:
        return fallen[0]
    w = dict(fell=None, iae=max(r["iae"] for r in runs), alpha_max=max(r["alpha_max"] for r in runs),
             level_end=[min(r["level_end"][0] for r in runs), max(r["level_end"][1] for r in runs)],
             vm_max=max(r["vm_max"] for r in runs), du_at_limit=max(r["du_at_limit"] for r in runs),
             vm_std_settled=max(r["vm_std_settled"] for r in runs))
    for r in runs:
        if "trace" in r:
            w["trace"] = r["trace"]
    return w


def collect(done: dict) -> dict:
    res = {"setup": SETUP, "waves": {}, "qube": {}, "steps": {}, "pulses": {}}
    for n in ("before", "after", "lqmpc"):
        res["waves"][n] = {str(a): worst([done[("wave", (n, a, s))] for s in SEEDS]) for a in AMPLITUDES}
        res["qube"][n] = done[("qube", (n, 0))]
        res["steps"][n] = {str(d): done[("step", (n, d))] for d in STEPS}
    for k in PULSE_LIMITS:
        res["pulses"][k] = {str(s): done[("pulse", (k, s))] for s in PULSES}
    return res


def _merge(old: dict, done: dict) -> dict:
    """``old`` results with the parts in ``done`` recomputed."""
    full = {}
    for kind, args in tasks():
        if (kind, args) in done:
            full[(kind, args)] = done[(kind, args)]
    res = dict(old)
    kinds = {k for k, _ in done}
    for n in ("before", "after", "lqmpc"):
        if "wave" in kinds:
            res["waves"][n] = {str(a): worst([full[("wave", (n, a, s))] for s in SEEDS]) for a in AMPLITUDES}
        if "qube" in kinds:
            res["qube"][n] = full[("qube", (n, 0))]
        if "step" in kinds:
            res["steps"][n] = {str(d): full[("step", (n, d))] for d in STEPS}
    if "pulse" in kinds:
        res["pulses"] = {k: {str(s): full[("pulse", (k, s))] for s in PULSES} for k in PULSE_LIMITS}
    return res


# ------------------------------------------------------------------ report
def _fell(r):
    return f"fell at {r['fell']:.2f} s" if r.get("fell") else None


def report(res: dict) -> str:
    L = ["# Big moves, arm travel, a tuning per rig (generated by `benchmarks/study_moves.py`: do not edit)", "",
         f"Setup: {res['setup']}.  Angles in deg, IAE in deg s, \"level end\" = arm error at the end of each "
         "completed level (range).  Every figure: `moves.json`; plot: `moves.png`.", "",
         "## Square waves (full mismatch, worst of 3 noise seeds)", "",
         "| wave | controller | IAE | level end | max \\|alpha\\| | max \\|Vm\\| |", "|---|---|---|---|---|---|"]
    for a in map(str, AMPLITUDES):
        for n in ("before", "after", "lqmpc"):
            r = res["waves"][n][a]
            cells = _fell(r) or (f"{r['iae']:.0f} | {r['level_end'][0]:.2f}-{r['level_end'][1]:.2f} | "
                                 f"{r['alpha_max']:.2f} | {r['vm_max']:.1f}")
            L.append(f"| +-{a} | {n} | {cells} |")
    L += ["", "## Single steps (full mismatch): time until the arm stays within 5 deg", "",
          "| step | " + " | ".join(("before", "after", "lqmpc")) + " |", "|---|---|---|---|"]
    for d in map(str, STEPS):
        cells = [_fell(res["steps"][n][d]) or f"{res['steps'][n][d]['time_to_5deg']:.2f} s "
                 f"({res['steps'][n][d]['vm_max']:.1f} V)" for n in ("before", "after", "lqmpc")]
        L.append(f"| {d} deg | " + " | ".join(cells) + " |")
    L += ["", "## 20 ms torque pulses on the pendulum, balancing at 0 (full mismatch, after)", "",
          "| pulse, N.m | " + " | ".join(f"{k}: max \\|theta\\|, max \\|alpha\\|" for k in PULSE_LIMITS) + " |",
          "|---|---|---|"]
    for s in map(str, PULSES):
        cells = []
        for k in PULSE_LIMITS:
            r = res["pulses"][k][s]
            cells.append(("fell, " if r["fell"] else "") + f"{r['theta_max']:.1f}, {r['alpha_max']:.1f}")
        L.append(f"| {s} | " + " | ".join(cells) + " |")
    L += ["", "## QUBE-Servo 2, +-20 deg square wave (rig-like: 2048 counts, 2e-3 N.m Coulomb, 0.05 V dead zone)", "",
          "| controller | \\|du\\| at limit after 5 s | settled Vm std, V | level end | IAE |", "|---|---|---|---|---|"]
    for n in ("before", "after", "lqmpc"):
        r = res["qube"][n]
        cells = _fell(r) or (f"{100 * r['du_at_limit']:.1f} % | {r['vm_std_settled']:.2f} | "
                             f"{r['level_end'][0]:.2f}-{r['level_end'][1]:.2f} | {r['iae']:.0f}")
        L.append(f"| {n} | {cells} |")
    L += ["", FINDINGS]
    return "\n".join(L)


FINDINGS = """## What causes what

* **The arm crept at about 20 deg/s on every large move because of the horizon.**  With m = 9 (18 ms)
  Problem 1 must end its horizon with the pendulum balanced (the slack of x_un, weight 1e6-1e8) and the
  arm at rest (the slack of x_i, 1e6): an arm that is to be accelerated and braked again needs the
  pendulum tilted first, which 18 ms of 1 V moves cannot undo, so the optimum moves the arm at the speed
  at which the two terminal slacks balance the set-point slack.  Measured while diagnosing (+-45 deg,
  level-end errors): the slack weights (Si 1e2-1e4 falls; Sy_theta 1e3-1e7: slower or falls), Qy_theta
  x100, R 0.1 and the Kalman filter (Qd 0) leave the 46 deg lag; a ramp of the set point alone does too
  (the arm cannot follow it faster); m = 12 halves it, m = 15 and 20 remove it.
* **A longer horizon alone leans the pendulum on small steps**: m = 15 gives 5.5 deg of alpha on the
  +-20 deg wave (m = 9: 1.7), because the first moves of any step saturate.  Planning each step as a
  trapezoidal move that takes 1.6 s (``Tuning.move_time``: the acceleration 4 d / 1.6^2 for a step of
  d, 0.5-6 rad/s^2, at most 4 rad/s) keeps the lean of small steps small and gives large ones the
  acceleration the pendulum allows.  With m = 20 the voltage needs R = 4 to stay as quiet in balance
  (Vm std 0.34 V with R = 1, 0.18 V with R = 4).
* **Arm travel.**  A soft constraint on the horizon's own 40 ms sees nothing of the arm's excursion
  after a pulse; on the prediction after the horizon with the input held it grows without bound; on
  the OPOM under the unconstrained controller (a dual-mode prediction, out to 0.2 s) it does see the
  excursion, and the constraint trades arm travel for pendulum lean: the pulse table.  The QUBE's catch
  swings its arm to 115-125 deg, and a travel limit up to 180 deg drops its nominal catch, so the QUBE
  preset has none.
* **The QUBE's chatter is the move weight at its encoder resolution.**  A count of its 2048-count
  encoder is twice the SRV02's, and its direct-drive motor (kt / Rm = 5e-3 N.m/V) needs far more voltage
  per torque: R = 1 put |du| at its limit in 28 % of the samples; R = 10 removes it.  The settled Vm std
  does not go below about 0.5 V with any R (up to 100), Rk (to 1 rad^2) or Qk tried: the Kalman gain on
  the unstable mode is the least that keeps it estimated, so one count of alpha always moves the input.
"""


def plot(res: dict, path: Path) -> None:
    from cosim.figstyle import WIDTH, use_style

    plt = use_style()

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(WIDTH, 3.4))
    for n, style in (("before", ":"), ("after", "-"), ("lqmpc", "--")):
        tr = res["waves"][n]["60"].get("trace")
        if tr:
            a1.plot(tr["t"], tr["theta"], style, label={"before": "m = 9, steps (before)", "after": "Tuning()",
                                                        "lqmpc": "LQ-MPC + Kalman"}[n])
    tr = res["waves"]["after"]["60"].get("trace")
    if tr:
        a1.plot(tr["t"], tr["ref"], "k", lw=0.6, label="set point")
    a1.set(xlabel="time (s)", ylabel=r"arm angle $\theta$ (deg)", title="+-60 deg square wave, full mismatch")
    for k, mk in zip(PULSE_LIMITS, ("o-", "s--"), strict=True):
        xs = [float(s) for s in res["pulses"][k]]
        ys = [res["pulses"][k][s]["theta_max"] for s in res["pulses"][k]]
        a2.plot(xs, ys, mk, label=k)
        fallen = [(x, y) for x, y, s in zip(xs, ys, res["pulses"][k], strict=True) if res["pulses"][k][s]["fell"]]
        if fallen:
            a2.plot(*zip(*fallen, strict=True), "rx", ms=10, label=f"{k}: fell")
    a2.axhline(60.0, color="k", lw=0.6, label="theta_max = 60 deg")
    a2.set(xlabel="20 ms torque pulse on the pendulum (N.m)", ylabel=r"max $|\theta|$ (deg)",
           title="arm travel after a pulse")
    save_figure(fig, (a1, a2), path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "studies")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report", action="store_true", help="only rewrite OUT/moves.md from OUT/moves.json")
    ap.add_argument("--part", action="append", choices=("wave", "qube", "step", "pulse"),
                    help="rerun only these parts, the others from OUT/moves.json")
    ap.add_argument("--replot", action="store_true", help="redraw OUT/moves.png and OUT/moves.md from OUT/moves.json")
    args = ap.parse_args(argv)
    if args.report or args.replot:
        res = json.loads((args.out / "moves.json").read_text())
        if args.replot:
            plot(res, args.out / "moves.png")
    else:
        todo = [t for t in tasks() if not args.part or t[0] in args.part]
        with ProcessPoolExecutor(args.workers) as ex:
            done = dict(ex.map(_task, todo))
        res = collect(done) if not args.part else _merge(json.loads((args.out / "moves.json").read_text()), done)
        (args.out / "moves.json").write_text(json.dumps(res, indent=1) + "\n")
        plot(res, args.out / "moves.png")
    (args.out / "moves.md").write_text(report(res) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
