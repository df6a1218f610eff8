"""The controller FMUs' variables (the contract in README.md, "The controller FMUs") and their
mapping onto the library.

FMI-free: the slave script only copies values between FMI and these functions; the variable
table both FMUs are built from (``variables.py``) is made of these rows.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from plant_fmu.parameters import PHYSICAL, PendulumParameters

from ..blocks import balance_law
from ..controller import PendulumController
from ..opom import REALIZATIONS
from ..outputs import BALANCE, SWING_UP, ControllerOutput
from ..supervisor import SwingUpSettings
from ..tuning import IO_DELAY_MAX, Tuning

#: the largest voltage limit an FMU takes, V: beyond any bench amplifier of these rigs (the presets' own
#: limits are 12 V and 10 V), so that no setting, and no restored state, can command more
V_LIMIT = 24.0

#: (lo, hi, lo included, hi included) of the parameters both FMUs check (the native one from its C table,
#: the Python one at set time and in a restored state), beyond what the library checks.  fall_angle < pi:
#: |alpha| is wrapped to [-pi, pi], so a larger one would never hand balance back to swing-up
RANGES = {"start_mode": (0, 1, True, True), "max_bad_samples": (1, 1000000, True, True),
          "io_delay": (0, IO_DELAY_MAX, True, True),
          "u_min": (-V_LIMIT, 0.0, True, True), "u_max": (0.0, V_LIMIT, True, True),
          "du_max": (0.0, V_LIMIT, False, True), "v_swing": (0.0, V_LIMIT, False, True),
          "fall_angle": (0.0, math.pi, False, False)}
NO_RANGE = (-math.inf, math.inf, False, False)

# (name, unit, description)
INPUTS = (
    ("theta", "rad", "measured arm angle"),
    ("alpha", "rad", "measured pendulum angle, 0 upright (any multiple of 2 pi)"),
    ("theta_ref", "rad", "arm-angle set point"),
)

# (name, type, unit, description)
OUTPUTS = (
    ("Vm", "Real", "V", "motor voltage command, held until the next sample"),
    ("mode", "Integer", "", "0 swing-up, 1 balance (IHMPC), 2 fault"),
    ("delta_y_theta", "Real", "rad", "slack of Eq. 8, theta channel"),
    ("delta_y_alpha", "Real", "rad", "slack of Eq. 8, alpha channel"),
    ("delta_un_1", "Real", "rad", "slack of Eq. 9, unstable state of theta"),
    ("delta_un_2", "Real", "rad", "slack of Eq. 9, unstable state of alpha"),
    ("delta_i", "Real", "rad/s", "slack of Eq. 10, integrating state of theta"),
    ("cost", "Real", "1", "Problem 1 objective at the optimum"),
    ("qp_status", "Integer", "", "0 solved, -1 no QP this sample, > 0 solver failure (fallback move)"),
    ("qp_iterations", "Integer", "", "QP solver iterations"),
    ("solve_time", "Real", "s", "QP solve wall time"),
)

_TUNING_SCALARS = {
    # FMU name: (description, unit)
    "m": ("control horizon (moves)", ""),
    "Ts": ("sample time; each doStep must be one sample", "s"),
    "Qy_theta": ("output weight on theta", "1/rad2"),
    "Qy_alpha": ("output weight on alpha", "1/rad2"),
    "R": ("move weight", "1/V2"),
    "Sy_theta": ("weight of delta_y, theta", "1/rad2"),
    "Sy_alpha": ("weight of delta_y, alpha", "1/rad2"),
    "Sun_1": ("weight of delta_un, theta's copy", "1/rad2"),
    "Sun_2": ("weight of delta_un, alpha's copy", "1/rad2"),
    "Si": ("weight of delta_i", "s2/rad2"),
    "u_min": ("lower voltage limit", "V"),
    "u_max": ("upper voltage limit", "V"),
    "du_max": ("move limit per sample", "V"),
}
N_STATES, N_OUTPUTS = 9, 2  # the pendulum's OPOM (seed Eqs. 4-5) and its measurements
for _i in range(N_STATES):
    _TUNING_SCALARS[f"Qk[{_i + 1}]"] = (f"Kalman process noise, diagonal entry {_i + 1} (order s st un i)",
                                        "rad2/s2" if _i == N_STATES - 1 else "rad2")  # x_i: rad/s
for _i in range(N_OUTPUTS):
    _TUNING_SCALARS[f"Rk[{_i + 1}]"] = (f"Kalman measurement noise, diagonal entry {_i + 1} (theta, alpha)", "rad2")
_TUNING_SCALARS["Qd"] = ("Kalman process noise on the input (adds B Qd B' to Qk; 0 = none)", "V2")
_TUNING_SCALARS["io_delay"] = ("samples between an output and the plant's use of it, accounted for by the design "
                               "(1 for a parallel, Jacobi master)", "")
_TUNING_SCALARS["theta_max"] = ("arm travel limit |theta| <= theta_max (soft; set points clamped); 0 = none", "rad")
_TUNING_SCALARS["S_theta"] = ("weight of the arm-travel slack", "1/rad2")
_TUNING_SCALARS["move_time"] = ("a set-point step becomes a move planned to take this long; 0 = steps as they are", "s")
_TUNING_SCALARS["move_acc_min"] = ("the moves' least acceleration", "rad/s2")
_TUNING_SCALARS["move_acc_max"] = ("the moves' acceleration limit", "rad/s2")
_TUNING_SCALARS["move_rate"] = ("the moves' speed limit", "rad/s")

_SWING_SCALARS = {
    "mu": ("swing-up energy gain", "rad/s2"),
    "acc_max": ("swing-up arm acceleration limit", "rad/s2"),
    "k_theta": ("swing-up arm centering, position", "1/s2"),
    "k_theta_dot": ("swing-up arm centering, velocity", "1/s"),
    "v_swing": ("voltage limit while swinging", "V"),
    "E_ref": ("swing-up target energy (0 = upright)", "J"),
    "E_raise_max": ("the most the target energy is raised after passages that turned short of the catch window",
                    "J"),
    "catch_angle": ("|alpha| below which IHMPC takes over", "rad"),
    "catch_rate": ("|alpha_dot| below which IHMPC takes over", "rad/s"),
    "fall_angle": ("|alpha| beyond which swing-up resumes", "rad"),
    "velocity_cutoff": ("bandwidth of the velocity estimates", "rad/s"),
    "max_bad_samples": ("bad measurements in a row (non-finite or implausible) tolerated before fault; more "
                        "than one in five fault too", ""),
}

INTEGER_PARAMETERS = {"m", "start_mode", "max_bad_samples", "io_delay"}
STRING_PARAMETERS = {"preset": "srv02-rotpen", "tuning": "default", "terminal": "slacked", "balance": "ihmpc",
                     "realization": "output"}


def tuning_scalars(t: Tuning) -> dict[str, float]:
    """The FMU's scalar tuning parameters of ``t`` (its weight matrices must be diagonal)."""
    for name in ("Qy", "R", "Sy", "Sun", "Si", "Qk", "Rk", "Qd"):
        M = getattr(t, name)
        if np.count_nonzero(M - np.diag(np.diag(M))):
            raise ValueError(f"tuning field {name!r} is not diagonal: the FMU carries diagonal weights only")
    v = {
        "m": t.m, "Ts": t.dt, "Qy_theta": t.Qy[0, 0], "Qy_alpha": t.Qy[1, 1], "R": t.R[0, 0],
        "Sy_theta": t.Sy[0, 0], "Sy_alpha": t.Sy[1, 1], "Sun_1": t.Sun[0, 0], "Sun_2": t.Sun[1, 1],
        "Si": t.Si[0, 0], "u_min": t.u_min[0], "u_max": t.u_max[0], "du_max": t.du_max[0],
    }
    v.update({f"Qk[{i + 1}]": q for i, q in enumerate(np.diag(t.Qk))})
    v.update({f"Rk[{i + 1}]": r for i, r in enumerate(np.diag(t.Rk))})
    v["Qd"] = t.Qd[0, 0]
    v["io_delay"] = t.io_delay
    v["theta_max"], v["S_theta"] = (t.theta_max if math.isfinite(t.theta_max) else 0.0), t.S_theta
    v["move_time"], (v["move_acc_min"], v["move_acc_max"]), v["move_rate"] = t.move_time, t.move_acc, t.move_rate
    return v


def swing_scalars(s: SwingUpSettings) -> dict[str, float]:
    v = {k: getattr(s, k) for k in _SWING_SCALARS if k != "v_swing"}
    v["v_swing"] = s.v_max
    return v


def parameter_table() -> list[tuple[str, str, object, str, str]]:
    """(name, type, start, unit, description) of every parameter, starts = shipped defaults."""
    rows: list[tuple[str, str, object, str, str]] = []
    descriptions = {
        "preset": "rig the model parameters default to: srv02-rotpen or qube-servo2",
        "tuning": "tuning the tuning parameters default to: default (the preset's, Tuning.preset) or paper "
                  "(chapter section 4)",
        "terminal": "terminal constraints: slacked (Problem 1) or hard",
        "balance": "balance law after the catch: ihmpc (Problem 1), lqmpc (LQ-MPC + Kalman) or lqr (baselines)",
        "realization": "OPOM residue placement, the units of x_un, x_i and so of Sun, Si, Qk: output or residue",
    }
    for name, start in STRING_PARAMETERS.items():
        rows.append((name, "String", start, "", descriptions[name]))
    rows.append(("start_mode", "Integer", SWING_UP, "", "0 swing-up from hanging, 1 balance from near upright"))
    for name, value in tuning_scalars(Tuning.preset()).items():
        desc, unit = _TUNING_SCALARS[name]
        rows.append((name, "Integer" if name in INTEGER_PARAMETERS else "Real", value, unit, desc))
    for name, value in swing_scalars(SwingUpSettings.preset()).items():
        desc, unit = _SWING_SCALARS[name]
        rows.append((name, "Integer" if name in INTEGER_PARAMETERS else "Real", value, unit, desc))
    p = PendulumParameters.preset()
    for name, (*_, unit, meaning) in PHYSICAL.items():
        rows.append((name, "Real", getattr(p, name), unit.replace("^", ""), f"controller model: {meaning}"))
    return rows


def _range_text(lo, hi, lo_in, hi_in) -> str:
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def check_parameter(name: str, value, kind: str) -> None:
    """A parameter's value of FMI type ``kind``: of its type, finite, within its declared range (RANGES).
    Raises ValueError naming the parameter, its value and its range."""
    if kind == "String":
        if not isinstance(value, str):
            raise ValueError(f"parameter {name!r} = {value!r} is not a string")
        return
    integer = isinstance(value, int) and not isinstance(value, bool)
    if not (integer or (kind == "Real" and isinstance(value, float))):
        raise ValueError(f"parameter {name!r} = {value!r} is not {'an integer' if kind == 'Integer' else 'a number'}")
    lo, hi, lo_in, hi_in = RANGES.get(name, NO_RANGE)
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    inside = math.isfinite(v) and (lo <= v if lo_in else lo < v) and (v <= hi if hi_in else v < hi)
    if not inside:
        unit = _parameter_kinds_units()[name][1] if name in _parameter_kinds_units() else ""
        raise ValueError(f"parameter {name!r} = {value!r}{' ' + unit if unit else ''} is outside its allowed range "
                         f"{_range_text(lo, hi, lo_in, hi_in)}")


def check_parameters(values: dict) -> None:
    """check_parameter of every parameter in ``values`` (name -> value)."""
    info = _parameter_kinds_units()
    for name, value in values.items():
        if name in info:
            check_parameter(name, value, info[name][0])


@functools.cache
def _parameter_kinds_units() -> dict[str, tuple[str, str]]:
    return {n: (t, u) for n, t, _s, u, _d in parameter_table()}


def make_controller(values: dict, overridden: set[str]) -> PendulumController:
    """The controller for FMU parameter ``values``; only names in ``overridden`` replace the
    defaults of the chosen ``preset`` and ``tuning``.  Raises ValueError naming a bad one."""
    check_parameters(values)  # the declared ranges (the native FMU checks its C table's)
    preset = values["preset"]
    params = PendulumParameters.preset(preset, **{k: values[k] for k in PHYSICAL if k in overridden})

    base = {"default": lambda: Tuning.preset(preset), "paper": Tuning.paper}.get(values["tuning"])
    if base is None:
        raise ValueError(f"parameter 'tuning' = {values['tuning']!r} must be 'default' or 'paper'")
    t = tuning_scalars(base())
    t.update({k: values[k] for k in _TUNING_SCALARS if k in overridden})
    for k, v in t.items():
        if not math.isfinite(float(v)):
            raise ValueError(f"parameter {k!r} = {v!r} must be finite")
    tuning = Tuning(
        m=int(t["m"]), dt=t["Ts"], Qy=np.diag([t["Qy_theta"], t["Qy_alpha"]]), R=t["R"],
        Sy=np.diag([t["Sy_theta"], t["Sy_alpha"]]), Sun=np.diag([t["Sun_1"], t["Sun_2"]]), Si=t["Si"],
        du_max=t["du_max"], u_min=t["u_min"], u_max=t["u_max"],
        Qk=np.diag([t[f"Qk[{i + 1}]"] for i in range(N_STATES)]),
        Rk=np.diag([t[f"Rk[{i + 1}]"] for i in range(N_OUTPUTS)]), Qd=t["Qd"],
        realization=_realization(values["realization"]), io_delay=t["io_delay"],
        theta_max=t["theta_max"] or math.inf, S_theta=t["S_theta"],
        move_time=t["move_time"], move_acc=(t["move_acc_min"], t["move_acc_max"]), move_rate=t["move_rate"],
    )

    s = swing_scalars(SwingUpSettings.preset(preset))
    s.update({k: values[k] for k in _SWING_SCALARS if k in overridden})
    s["max_bad_samples"] = int(s["max_bad_samples"])
    s["v_max"] = s.pop("v_swing")
    swing = SwingUpSettings(**s)

    start_mode = int(values["start_mode"])
    if start_mode not in (SWING_UP, BALANCE):
        raise ValueError(f"parameter 'start_mode' = {start_mode} must be 0 (swing-up) or 1 (balance)")
    terminal = values["terminal"]
    if terminal not in ("slacked", "hard"):
        raise ValueError(f"parameter 'terminal' = {terminal!r} must be 'slacked' or 'hard'")
    balance = values["balance"]
    law = None if balance == "ihmpc" else balance_law(balance, params, tuning)
    return PendulumController(params, tuning, swing, start_mode=start_mode, terminal=terminal, balance=law)


def _realization(name: str) -> str:
    if name not in REALIZATIONS:
        raise ValueError(f"parameter 'realization' = {name!r} must be one of {', '.join(REALIZATIONS)}")
    return name


def output_values(out: ControllerOutput) -> dict[str, float | int]:
    """FMU output name -> value for one controller sample."""
    return {
        "Vm": out.Vm, "mode": out.mode,
        "delta_y_theta": float(out.delta_y[0]), "delta_y_alpha": float(out.delta_y[1]),
        "delta_un_1": float(out.delta_un[0]), "delta_un_2": float(out.delta_un[1]),
        "delta_i": float(out.delta_i[0]), "cost": out.cost, "qp_status": out.qp_status,
        "qp_iterations": out.qp_iterations, "solve_time": out.solve_time,
    }


#: the qp_status values a controller sample reports: not run, solved, a solver failure with the fallback move
QP_STATUS_CODES = (-1, 0, 1, 2, 3, 17, 18, 19)


def check_outputs(values: dict, snap: dict | None) -> None:
    """The output values of a restored FMU state: each of its type and finite, the codes valid, ``Vm`` the
    controller's held input and ``mode`` its supervisor's (of ``snap``; 0 V before initialization).
    Raises ValueError naming the output."""
    for name, kind, *_ in OUTPUTS:
        v = values[name]
        if kind == "Integer" and (isinstance(v, bool) or not isinstance(v, int)):
            raise ValueError(f"output {name!r} = {v!r} is not an integer")
        if kind == "Real" and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
            raise ValueError(f"output {name!r} = {v!r} is not a finite number")
    for name, ok in (("mode", values["mode"] in (0, 1, 2)), ("qp_status", values["qp_status"] in QP_STATUS_CODES),
                     ("qp_iterations", values["qp_iterations"] >= 0), ("cost", values["cost"] >= 0),
                     ("solve_time", values["solve_time"] >= 0)):
        if not ok:
            raise ValueError(f"output {name!r} = {values[name]!r} is not a value the controller reports")
    u = 0.0 if snap is None else snap.get("u") if isinstance(snap, dict) else None
    if values["Vm"] != u:
        raise ValueError(f"output 'Vm' = {values['Vm']!r} V is not the controller's held input ({u!r} V)")
    if snap is not None and values["mode"] != snap.get("mode"):
        raise ValueError(f"output 'mode' = {values['mode']!r} is not the supervisor's ({snap.get('mode')!r})")
