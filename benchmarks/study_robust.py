"""Swing-up and catch robustness study: both co-simulation orders, random rig mismatches, a declared delay.

    python benchmarks/study_robust.py [--out docs/studies] [--fmu-dir build] [--report]

Every run is ``cosim run paper`` through the native FMUs (``cosim.api.run``, no files written),
shortened to ``DURATION`` s: swing-up from hanging, catch, balance at theta_ref = 0 (the paper's
square wave starts at 10 s).  Plants: the paper's (rig-like encoders and noise) with a draw of
``DRAWS`` random rig mismatches (fixed seed ``SEED``): Coulomb friction 0-1e-2 N.m on the arm,
voltage dead zone 0-0.3 V, pendulum mass and length x0.85-1.15.  A draw is *caught* when the
controller is in balance mode within ``CATCH_BY`` s and it *holds* when it stays there to the end
(no fall).  Pumps: ``before`` (mu = 50 rad/s^2, E_ref = 0, no raise: the preset before this
study), ``fixed`` (mu = 200, a fixed target E_ref = 0.05 J = 0.24 d, no raise) and ``after`` (the
presets' defaults: mu = 200, E_ref = 0.01 J, raised after near misses up to E_raise_max = 0.063 J),
in Gauss-Seidel and Jacobi order.  The catch's cost: max |theta| over the second after the catch.

The declared delay (``Tuning.io_delay``) against a real one (``cosim.closed_loop.simulate(delay=n)``,
Python loop, SRV02): the balance window (rig-like encoders, theta_ref = 0, figures over 5-10 s), the
issue's square wave (full mismatch, +-20 deg, period 5 s from 1 s, 20 s) and swing-up from hanging
on both presets.  Beyond the target: the QUBE-Servo 2 preset over the same draws (its plant's
parameters scaled; Python loop, delay 0 and 1 sample), where 1e-2 N.m of Coulomb friction is 2 V
of its motor.

Writes ``OUT/robust.json`` (every run) and ``OUT/robust.md`` (the tables, generated from the JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cosim import api
from cosim.closed_loop import simulate
from cosim.metrics import level_end_errors
from cosim.signals import square_wave
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE
from ihmpc_fmu.tuning import Tuning
from plant_fmu import PendulumParameters
from plant_fmu.model import Mismatch

SEED, DRAWS = 20, 30
DURATION, CATCH_BY = 12.0, 10.0
ORDERS = ("gauss-seidel", "jacobi")
PUMPS = {"before": ["controller.mu=50", "controller.E_ref=0", "controller.E_raise_max=0"],
         "fixed": ["controller.E_ref=0.05", "controller.E_raise_max=0"], "after": []}
SETUP = (f"cosim run paper (native FMUs, SRV02 + ROTPEN, rig-like encoders), {DURATION:g} s from hanging; "
         f"{DRAWS} random rig draws (seed {SEED}): Coulomb 0-1e-2 N.m, dead zone 0-0.3 V, mp and Lp x0.85-1.15; "
         f"caught = balance mode within {CATCH_BY:g} s, held = no fall to the end")


def draws(n: int = DRAWS, seed: int = SEED) -> list[dict]:
    """The random rig mismatches: plant parameters of the plant FMU."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append({"tau_coulomb": float(rng.uniform(0.0, 1e-2)), "V_deadzone": float(rng.uniform(0.0, 0.3)),
                    "mp_scale": float(rng.uniform(0.85, 1.15)), "Lp_scale": float(rng.uniform(0.85, 1.15))})
    return out


def swing_run(plant: dict, order: str, controller: list[str] = (), fmu_dir="build",
              duration: float = DURATION) -> dict:
    """One shortened ``paper`` run: catch time (s or None) and whether it fell after the catch."""
    overrides = [f"scenario.duration={duration}", *(f"plant.{k}={v!r}" for k, v in plant.items()), *controller]
    res, s = api.run("paper", overrides=overrides, order=order, fmu_dir=fmu_dir, figures=False)
    m = s["metrics"]
    theta_max = None
    if m["catch_time"] is not None:
        k = int(np.argmax(res["mode"] == BALANCE))
        theta_max = float(np.degrees(np.max(np.abs(res["theta"][k:k + 500]))))
    return {"catch_time": m["catch_time"], "fell": bool(m["fell"]), "theta_max_after_catch": theta_max}


P = PendulumParameters.preset("srv02-rotpen")
FULL = Mismatch.rig_like(P).replace(tau_coulomb=5e-3, V_deadzone=0.1, scales={"Beq": 1.5})
X0, FALL = (0.0, 0.05, 0.0, 0.0), math.radians(45.0)
#: (declared, real) delays, samples
DELAYS = ((0, 0), (0, 1), (1, 1), (3, 3), (0, 5), (5, 5), (10, 10), (0, 10))
SWING_DELAYS = ((0, 0), (0, 5), (5, 5), (0, 10), (10, 10))
SWING_PRESETS = ("srv02-rotpen", "qube-servo2")


def delay_balance(declared: int, real: int) -> dict:
    c = PendulumController(P, Tuning(io_delay=declared), start_mode=BALANCE)
    r = simulate(P, 10.0, controller=c, x0=X0, mismatch=Mismatch.rig_like(P, noise_seed=1), delay=real,
                 stop_angle=FALL)
    t = r["time"]
    if len(t) < 5000:
        return {"fell": float(t[-1])}
    w = t >= 5.0
    return {"fell": None, "du_at_limit": float(np.mean(np.abs(r["du"][w]) >= 0.999)),
            "vm_std": float(np.std(r["Vm"][w]))}


def delay_square(declared: int, real: int) -> dict:
    c = PendulumController(P, Tuning(io_delay=declared), start_mode=BALANCE)
    r = simulate(P, 20.0, controller=c, x0=X0, mismatch=FULL, delay=real, stop_angle=FALL,
                 theta_ref=square_wave(math.radians(20.0), 5.0, start=1.0))
    t = r["time"]
    if len(t) < 10000:
        return {"fell": float(t[-1])}
    ends = level_end_errors(t, r["theta_true"], r["theta_ref"], start=1.0)[:-1]
    return {"fell": None, "alpha_max": float(np.degrees(np.max(np.abs(r["alpha_true"][t >= 1.0])))),
            "iae": float(np.degrees(np.sum(np.abs(r["theta_true"] - r["theta_ref"])) * c.dt)),
            "level_end": float(np.degrees(np.max(ends))),
            "du_at_limit": float(np.mean(np.abs(r["du"][t >= 5.0]) >= 0.999))}


def delay_swing(preset: str, declared: int, real: int) -> dict:
    """Swing-up from hanging, 12 s: catch time and whether it stayed in balance."""
    p = PendulumParameters.preset(preset)
    r = simulate(p, 12.0, controller=PendulumController(p, Tuning(io_delay=declared)), delay=real,
                 mismatch=Mismatch.rig_like(p, noise_seed=1))
    bal = r["mode"] == BALANCE
    if not bal.any():
        return {"catch_time": None, "fell": False}
    k = int(np.argmax(bal))
    return {"catch_time": float(r["time"][k]), "fell": bool(not bal[k:].all())}


def qube_draw(plant: dict, delay: int) -> dict:
    """A rig draw on the QUBE preset (Python loop): caught within CATCH_BY s and held 3 s after."""
    p = PendulumParameters.preset("qube-servo2")
    m = Mismatch.rig_like(p, noise_seed=1).replace(
        tau_coulomb=plant["tau_coulomb"], V_deadzone=plant["V_deadzone"],
        scales={"mp": plant["mp_scale"], "Lp": plant["Lp_scale"]})
    r = simulate(p, DURATION, controller=PendulumController(p), delay=delay, mismatch=m)
    bal = r["mode"] == BALANCE
    if not bal.any():
        return {"catch_time": None, "fell": False}
    k = int(np.argmax(bal))
    return {"catch_time": float(r["time"][k]), "fell": bool(not bal[k:].all())}


def evaluate(fmu_dir="build") -> dict:
    plants = draws()
    runs = {}
    for pump, ctrl in PUMPS.items():
        for order in ORDERS:
            runs[f"{pump}/{order}"] = [swing_run(p, order, ctrl, fmu_dir) for p in plants]
    delay = [{"declared": d, "real": r, "balance": delay_balance(d, r), "square": delay_square(d, r)}
             for d, r in DELAYS]
    swing = [{"preset": pr, "declared": d, "real": r, **delay_swing(pr, d, r)}
             for pr in SWING_PRESETS for d, r in SWING_DELAYS]
    qube = {f"delay {d}": [qube_draw(p, d) for p in plants] for d in (0, 1)}
    return {"setup": SETUP, "draws": plants, "runs": runs, "delay": delay, "delay_swing": swing, "qube": qube}





def tally(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["catch_time"] is not None and r["catch_time"] <= CATCH_BY and not r["fell"]]
    times = [r["catch_time"] for r in ok]
    arm = [r["theta_max_after_catch"] for r in ok if r.get("theta_max_after_catch") is not None]
    return {"caught": len(ok), "of": len(rows), "never": sum(r["catch_time"] is None for r in rows),
            "fell": sum(r["fell"] for r in rows),
            "catch_min": min(times) if times else None, "catch_max": max(times) if times else None,
            "arm_median": float(np.median(arm)) if arm else None, "arm_max": max(arm) if arm else None}


def report(results: dict) -> str:
    lines = ["# Swing-up robustness: both orders, random rig mismatches", "",
             "Generated by `benchmarks/study_robust.py` from `robust.json`.", "", results["setup"] + ".", "",
             f"| pump | order | caught within {CATCH_BY:g} s and held | never caught | fell | catch times (s) | "
             "\\|theta\\| in the second after the catch, median / max (deg) |",
             "|---|---|---|---|---|---|---|"]
    for key, rows in results["runs"].items():
        pump, order = key.split("/")
        t = tally(rows)
        span = "-" if t["catch_min"] is None else f"{t['catch_min']:.2f}-{t['catch_max']:.2f}"
        arm = "-" if t["arm_median"] is None else f"{t['arm_median']:.1f} / {t['arm_max']:.1f}"
        lines.append(f"| {pump} | {order} | {t['caught']} of {t['of']} | {t['never']} | {t['fell']} | {span} | {arm} |")
    lines += ["", "Draws the pump before missed (pendulum mass and length scales):", ""]
    for key in ("before/gauss-seidel", "before/jacobi"):
        missed = [d for d, r in zip(results["draws"], results["runs"][key], strict=True)
                  if r["catch_time"] is None or r["catch_time"] > CATCH_BY or r["fell"]]
        cells = ", ".join(f"mp x{d['mp_scale']:.2f} Lp x{d['Lp_scale']:.2f}" for d in missed[:12])
        lines.append(f"* {key.split('/')[1]}: {len(missed)}; {cells}{' ...' if len(missed) > 12 else ''}")
    if "qube" in results:
        lines += ["", "QUBE-Servo 2 preset, the same draws (Python loop, 12 s; 1e-2 N.m is 2 V of its motor):", "",
                  f"| delay | caught within {CATCH_BY:g} s and held | never caught | fell | catch times (s) |",
                  "|---|---|---|---|---|"]
        for key, rows in results["qube"].items():
            t = tally(rows)
            span = "-" if t["catch_min"] is None else f"{t['catch_min']:.2f}-{t['catch_max']:.2f}"
            lines.append(f"| {key.split()[1]} sample(s) | {t['caught']} of {t['of']} | {t['never']} | {t['fell']} | "
                         f"{span} |")
        missed = [d for key in results["qube"] for d, r in zip(results["draws"], results["qube"][key], strict=True)
                  if r["catch_time"] is None or r["catch_time"] > CATCH_BY or r["fell"]]
        for d in missed:
            lines.append(f"\nMissed: Coulomb {d['tau_coulomb']:.1e} N.m, dead zone {d['V_deadzone']:.2f} V, "
                         f"mp x{d['mp_scale']:.2f}, Lp x{d['Lp_scale']:.2f}.")
    if "delay" in results:
        lines += ["", "## A declared delay (`Tuning.io_delay`) against a real one", "",
                  "Python loop (`cosim.closed_loop.simulate(delay=n)`), SRV02.  Balance: rig-like encoders, "
                  "theta_ref = 0, 5-10 s.  Square wave: full mismatch, +-20 deg, period 5 s from 1 s, 20 s "
                  "(level end: the worst arm error at a complete level's end; |du| at limit after 5 s).", "",
                  "| io_delay / real | balance: \\|du\\| at limit, Vm std | square wave: max \\|alpha\\|, IAE, "
                  "worst level end, \\|du\\| at limit |", "|---|---|---|"]
        for row in results["delay"]:
            b, q = row["balance"], row["square"]
            bc = f"falls at {b['fell']:.2f} s" if b["fell"] else f"{100 * b['du_at_limit']:.1f} %, {b['vm_std']:.2f} V"
            qc = (f"falls at {q['fell']:.2f} s" if q["fell"] else
                  f"{q['alpha_max']:.2f} deg, {q['iae']:.0f} deg s, {q['level_end']:.2f} deg, "
                  f"{100 * q['du_at_limit']:.1f} %")
            lines.append(f"| {row['declared']} / {row['real']} | {bc} | {qc} |")
        lines += ["", "Swing-up from hanging (rig-like encoders), 12 s:", "",
                  "| preset | io_delay / real | catch (s) | fell |", "|---|---|---|---|"]
        for row in results["delay_swing"]:
            ct = "never" if row["catch_time"] is None else f"{row['catch_time']:.3f}"
            fell = "yes" if row["fell"] else "no"
            lines.append(f"| {row['preset']} | {row['declared']} / {row['real']} | {ct} | {fell} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/studies")
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--report", action="store_true", help="only regenerate robust.md from robust.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.report:
        results = json.loads((out / "robust.json").read_text())
    else:
        results = evaluate(args.fmu_dir)
        (out / "robust.json").write_text(json.dumps(results, indent=1))
    (out / "robust.md").write_text(report(results))
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
