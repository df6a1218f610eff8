"""Swing-up and catch robustness study: both co-simulation orders, random rig mismatches, a declared delay.

    python benchmarks/study_robust.py [--out docs/studies] [--fmu-dir build] [--report] [--part NAME ...]

``--part`` reruns only some parts (pumps, after, compare, delay, qube, qube_voltage) and merges them
into ``robust.json``, which records the control horizon each part was made at (``made_at_m``); parts
can run side by side.  Every part at the shipped tuning takes about 40 min of one core of this 2-core VM.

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

The QUBE-Servo 2's settled voltage (``qube_voltage``): its +-20 deg square wave (rig-like: 2048-count
encoders + 2e-3 N.m Coulomb + 0.05 V dead zone; period 5 s from 1 s, 20 s, balance mode from alpha =
0.05 rad, as ``benchmarks/study_moves.py``) and its balance at theta_ref = 0 (5-10 s) over the move
weight R (the knob), beside the LQ-MPC; and at the shipped R the plant's mismatch taken apart (no
friction and dead zone; friction and dead zone without quantization and noise; nominal).

Writes ``OUT/robust.json`` (every run) and ``OUT/robust.md`` (the tables, generated from the JSON).
"""

from __future__ import annotations

import argparse
import fcntl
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


def evaluate_part(part: str, fmu_dir="build") -> dict:
    """The entries of ``robust.json`` one part makes: "pumps" (every pump, both orders, native FMUs),
    "after" (the shipped pump only), "compare" (the pumps it is compared with), "delay" (the declared
    delay's rows), "qube" (the QUBE's draws),
    "qube_voltage"."""
    plants = draws()
    if part in ("pumps", "after", "compare"):
        pumps = {"pumps": PUMPS, "after": {"after": PUMPS["after"]},
                 "compare": {k: v for k, v in PUMPS.items() if k != "after"}}[part]
        return {"runs": {f"{pump}/{order}": [swing_run(p, order, ctrl, fmu_dir) for p in plants]
                         for pump, ctrl in pumps.items() for order in ORDERS}}
    if part == "delay":
        delay = [{"declared": d, "real": r, "balance": delay_balance(d, r), "square": delay_square(d, r)}
                 for d, r in DELAYS]
        swing = [{"preset": pr, "declared": d, "real": r, **delay_swing(pr, d, r)}
                 for pr in SWING_PRESETS for d, r in SWING_DELAYS]
        return {"delay": delay, "delay_swing": swing}
    if part == "qube":
        return {"qube": {f"delay {d}": [qube_draw(p, d) for p in plants] for d in (0, 1)}}
    if part == "qube_voltage":
        return {"qube_voltage": qube_voltage()}
    raise ValueError(f"unknown part {part!r}; choose one of {', '.join(PARTS)}")


PARTS = ("pumps", "after", "compare", "delay", "qube", "qube_voltage")


def merge(results: dict, part: str, entries: dict) -> dict:
    """``entries`` of ``part`` into ``results`` (runs merged per key), with the control horizon they were made at."""
    for key, value in entries.items():
        if key == "runs":
            results.setdefault("runs", {}).update(value)
        else:
            results[key] = value
    m = Tuning().m
    made = results.setdefault("made_at_m", {})
    for key in entries.get("runs", {}):
        made[f"runs {key}"] = m
    for key in entries:
        if key != "runs":
            made[key] = m
    results.update(setup=SETUP, draws=draws())
    return results


QUBE = PendulumParameters.preset("qube-servo2")
QUBE_RIG = Mismatch.rig_like(QUBE).replace(tau_coulomb=2e-3, V_deadzone=0.05)
#: the knob of the QUBE's voltage trade-off: the move weight R (1/V^2)
QUBE_R_SWEEP = (10.0, 20.0, 40.0, 80.0, 160.0)
#: at the shipped R, the QUBE's rig-like mismatch taken apart
QUBE_PARTS = {"rig-like": QUBE_RIG, "rig-like, Coulomb 1e-3 N.m": QUBE_RIG.replace(tau_coulomb=1e-3),
              "rig-like, Coulomb 0.5e-3 N.m": QUBE_RIG.replace(tau_coulomb=5e-4),
              "no friction, no dead zone": Mismatch.rig_like(QUBE),
              "friction and dead zone only": Mismatch(tau_coulomb=2e-3, V_deadzone=0.05), "nominal": Mismatch()}


def qube_wave(R: float | None, mismatch: Mismatch = QUBE_RIG, law: str = "ihmpc") -> dict:
    """The QUBE's +-20 deg square wave (period 5 s from 1 s, 20 s) and its balance at 0 (10 s, figures over
    5-10 s) with move weight ``R`` (None: the preset's); ``law`` "lqmpc": the LQ-MPC + KF, same limits."""
    from ihmpc_fmu.blocks import balance_law

    t = Tuning.preset("qube-servo2") if R is None else Tuning.preset("qube-servo2").replace(R=R)
    out = {"R": float(t.R[0, 0])}
    wave = square_wave(math.radians(20.0), 5.0, start=1.0)
    for part, duration, ref in (("wave", 20.0, wave), ("balance", 10.0, 0.0)):
        block = balance_law(law, QUBE, t) if law != "ihmpc" else None
        c = PendulumController(QUBE, t, start_mode=BALANCE, balance=block)
        r = simulate(QUBE, duration, controller=c, x0=X0, mismatch=mismatch, theta_ref=ref, stop_angle=FALL)
        time = r["time"]
        if len(time) < round(duration / t.dt):
            out[part] = {"fell": float(time[-1])}
            continue
        w = time >= 5.0
        err = np.abs(r["theta_true"] - r["theta_ref"])
        row = {"fell": None, "du_at_limit": float(np.mean(np.abs(r["du"][w]) >= 0.999 * float(t.du_max[0])))}
        if part == "wave":  # settled = the last second of each level (study_moves' figure)
            level = np.floor((time - 1.0) / 2.5)
            settled = w & (((time - 1.0) % 2.5) >= 1.5)
            within = [float(np.std(r["Vm"][settled & (level == k)])) for k in np.unique(level[settled])]
            means = [float(np.mean(r["Vm"][settled & (level == k)])) for k in np.unique(level[settled])]
            ends = np.degrees(level_end_errors(time, r["theta_true"], r["theta_ref"], start=1.0)[:-1])
            row.update(vm_std_settled=float(np.std(r["Vm"][settled])), vm_std_within=float(np.mean(within)),
                       vm_mean_abs=float(np.mean(np.abs(means))), level_end=[float(ends.min()), float(ends.max())],
                       iae=float(np.degrees(np.sum(err) * t.dt)),
                       alpha_max=float(np.degrees(np.max(np.abs(r["alpha_true"][time >= 1.0])))))
        else:
            row.update(vm_std=float(np.std(r["Vm"][w])), arm=float(np.degrees(np.mean(err[w]))),
                       moving=float(np.mean(np.abs(np.diff(r["theta_true"])[w[1:]]) > 1e-3 * t.dt)))
        out[part] = row
    return out


def qube_voltage() -> dict:
    """The QUBE's settled voltage over the move weight R, the LQ-MPC's, and the mismatch taken apart."""
    return {"R": [qube_wave(R) for R in QUBE_R_SWEEP], "lqmpc": qube_wave(None, law="lqmpc"),
            "parts": {name: qube_wave(None, mm) for name, mm in QUBE_PARTS.items()}}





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
    for key, rows in results.get("runs", {}).items():
        pump, order = key.split("/")
        t = tally(rows)
        span = "-" if t["catch_min"] is None else f"{t['catch_min']:.2f}-{t['catch_max']:.2f}"
        arm = "-" if t["arm_median"] is None else f"{t['arm_median']:.1f} / {t['arm_max']:.1f}"
        m = results.get("made_at_m", {}).get(f"runs {key}", 9)
        label = pump if m == Tuning().m else f"{pump} (m = {m}, an earlier run)"
        lines.append(f"| {label} | {order} | {t['caught']} of {t['of']} | {t['never']} | {t['fell']} | {span} | "
                     f"{arm} |")
    lines += ["", "Draws the pump before missed (pendulum mass and length scales):", ""]
    for key in (k for k in ("before/gauss-seidel", "before/jacobi") if k in results.get("runs", {})):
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
    if "qube_voltage" in results:
        lines += qube_voltage_report(results["qube_voltage"])
    lines += targets_report(results)
    return "\n".join(lines) + "\n"


def _holds(ok: bool) -> str:
    return "holds" if ok else "**does not hold**"


def targets_report(results: dict) -> list[str]:
    """The issue's targets this study measures, each with its figure and whether it holds."""
    lines = ["", "## The targets", "", "| target | measured | |", "|---|---|---|"]
    for order in (o for o in ORDERS if f"after/{o}" in results.get("runs", {})):
        t = tally(results["runs"][f"after/{order}"])
        span = "-" if t["catch_max"] is None else f"{t['catch_min']:.2f}-{t['catch_max']:.2f} s"
        lines.append(f"| swing-up, 30 rig draws, {order}: 30 of 30 caught within {CATCH_BY:g} s, none falls | "
                     f"{t['caught']} of {t['of']}, {t['fell']} fell, {span} | {_holds(t['caught'] == t['of'])} |")
    for key, rows in results.get("qube", {}).items():
        t = tally(rows)
        lines.append(f"| QUBE-Servo 2, the same draws, {key.split()[1]} sample(s) of delay (beyond the target) | "
                     f"{t['caught']} of {t['of']}, {t['fell']} fell | {_holds(t['caught'] == t['of'])} |")
    for row in results.get("delay", []):
        b, q = row["balance"], row["square"]
        if (row["declared"], row["real"]) == (5, 5):
            ok = not b["fell"] and not q["fell"] and max(b["du_at_limit"], q["du_at_limit"]) <= 0.01 \
                and q["level_end"] <= 1.0
            lines.append(f"| io_delay 5 with 5 real: balanced, \\|du\\| at limit <= 1 %, arm error <= 1 deg | "
                         f"balance {100 * b['du_at_limit']:.1f} %, square wave {100 * q['du_at_limit']:.1f} %, "
                         f"worst level end {q['level_end']:.2f} deg | {_holds(ok)} |")
        if (row["declared"], row["real"]) == (10, 10):
            ok = not b["fell"] and not q["fell"]
            lines.append(f"| io_delay 10 with 10 real: balanced | balance and square wave: "
                         f"{'balanced' if ok else 'falls'} | {_holds(ok)} |")
    if "qube_voltage" in results:
        q = results["qube_voltage"]
        shipped, lq = q["parts"]["rig-like"]["wave"], q["lqmpc"]["wave"]
        lines += [f"| QUBE-Servo 2 rig-like: \\|du\\| at limit <= 1 % after 5 s | "
                  f"{100 * shipped['du_at_limit']:.1f} % | {_holds(shipped['du_at_limit'] <= 0.01)} |",
                  f"| QUBE-Servo 2 rig-like: settled Vm std <= 0.3 V | {shipped['vm_std_settled']:.2f} V | "
                  f"{_holds(shipped['vm_std_settled'] <= 0.3)} |",
                  f"| QUBE-Servo 2 rig-like: arm error <= the LQ-MPC's | level ends {shipped['level_end'][0]:.2f}-"
                  f"{shipped['level_end'][1]:.2f} deg, LQ-MPC {lq['level_end'][0]:.2f}-{lq['level_end'][1]:.2f} | "
                  f"{_holds(shipped['level_end'][1] <= lq['level_end'][1])} |"]
    return lines


def _qube_row(label: str, r: dict) -> str:
    w, b = r["wave"], r["balance"]
    if w["fell"] or b["fell"]:
        return f"| {label} | falls | | | | | | |"
    return (f"| {label} | {w['vm_std_settled']:.2f} | {w['vm_std_within']:.2f} | {w['vm_mean_abs']:.2f} | "
            f"{100 * w['du_at_limit']:.1f} % | {w['level_end'][0]:.2f}-{w['level_end'][1]:.2f} | {w['iae']:.0f} | "
            f"{b['vm_std']:.2f} V, {b['arm']:.2f} deg, {100 * b['moving']:.0f} % |")


def qube_voltage_report(q: dict) -> list[str]:
    head = ["| {} | settled Vm std, V | within a level, V | \\|level mean\\|, V | \\|du\\| at limit | level end, deg | "
            "IAE, deg s | balance at 0: Vm std, mean \\|theta\\|, arm moving |", "|---|---|---|---|---|---|---|---|"]
    lines = ["", "## The QUBE-Servo 2's settled voltage", "",
             "+-20 deg square wave, period 5 s from 1 s, 20 s, rig-like (2048-count encoders and half a count of "
             "noise, 2e-3 N.m Coulomb, 0.05 V dead zone), balance mode from alpha = 0.05 rad "
             "(`benchmarks/study_moves.py`'s run).  Settled = the last second of each level after 5 s, pooled "
             "(the figure of the target); within a "
             "level = the mean of each level's own std; level mean = the mean |Vm| of each level's settled second.  "
             "Balance at theta_ref = 0, 10 s, figures over 5-10 s (arm moving: |theta_dot| > 1e-3 rad/s).", "",
             "Over the move weight R (`Tuning.preset(\"qube-servo2\").replace(R=...)`), and the LQ-MPC + KF (same "
             "limits):", "", head[0].format("R"), head[1]]
    lines += [_qube_row(f"{r['R']:g}", r) for r in q["R"]]
    lines += [_qube_row("LQ-MPC", q["lqmpc"]), "", "At the shipped R, the mismatch taken apart:", "",
              head[0].format("plant"), head[1]]
    lines += [_qube_row(name, r) for name, r in q["parts"].items()]
    lines += ["", QUBE_FINDINGS]
    return lines


QUBE_FINDINGS = """What holds the settled voltage up is the QUBE's Coulomb friction, not its encoder.  2e-3 N.m is
0.4 V of its direct-drive motor (kt / Rm = 5e-3 N.m/V), 0.45 V with the dead zone, before the arm moves
at all.  An inverted pendulum cannot be balanced with its arm at rest, so the arm slides, or sticks and
slips, in most samples, and in every sample it moves the voltage is beyond 0.45 V: without quantization
and noise the loop is deterministic and still leaves 0.46 V (the arm creeping onto each level against the
friction: the level's mean voltage), and 0.47 V in balance.  The quantization and noise alone leave what
the move weight R can take away (the std within a level falls from 0.50 V at R = 10 to 0.21 V at 160);
over R the pooled settled std levels off at 0.48 V while the arm error in balance grows (0.22 to 0.50
deg).  The preset takes R = 40: |du| never at its limit, the settled std 0.49 V against the LQ-MPC's 0.92
V, the arm error within its.  0.3 V on this plant would need a law that holds the arm still most of the
time (pulses or dither about the stiction), which Problem 1's linear model cannot plan; with less
friction (0.5e-3 N.m) the preset gets there."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/studies")
    ap.add_argument("--fmu-dir", default="build")
    ap.add_argument("--report", action="store_true", help="only regenerate robust.md from robust.json")
    ap.add_argument("--part", action="append", choices=("all", *PARTS),
                    help="rerun only these parts (repeatable; the others are kept from robust.json): pumps (every "
                         "pump, both orders), after (the shipped pump), compare (the others), delay, qube (its "
                         "draws), qube_voltage")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "robust.json"
    if args.report:
        results = json.loads(path.read_text())
    else:
        every = [p for p in PARTS if p not in ("after", "compare")]
        parts = every if not args.part or "all" in args.part else args.part
        for part in parts:
            entries = evaluate_part(part, args.fmu_dir)
            with open(path, "a") as lock:  # parts run side by side merge one at a time (an advisory lock)
                fcntl.flock(lock, fcntl.LOCK_EX)
                results = merge(json.loads(path.read_text()) if path.stat().st_size else {}, part, entries)
                path.write_text(json.dumps(results, indent=1))
    (out / "robust.md").write_text(report(results))
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
