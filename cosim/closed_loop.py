"""The loop without FMUs: a controller block against the Python reference plant (seed Eq. 1).

One loop for tests, studies and benchmarks.  Gauss-Seidel like the rig (and ``cosim run``'s
default order): at each sample the plant is measured, the controller computes the voltage, and
the plant advances one sample with it held.

A controller block is any object with ``dt`` (its sample time, s), ``reset()`` and
``step(theta, alpha, theta_ref) -> ControllerOutput`` (``ihmpc_fmu.outputs``), the protocol
``ihmpc_fmu.blocks.ControllerBlock``: ``PendulumController``, ``LQMPCBalance`` and ``LQRBalance``
are three, and ``ihmpc_fmu.blocks.make_block`` makes them by name.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np

from ihmpc_fmu.blocks import make_block
from ihmpc_fmu.controller import PendulumController
from ihmpc_fmu.outputs import BALANCE, SLACK_NAMES, SWING_UP, ControllerOutput
from ihmpc_fmu.supervisor import wrap_angle
from plant_fmu.model import Mismatch, PendulumSimulator
from plant_fmu.parameters import PendulumParameters

from .signals import Signal

HANGING = (0.0, math.pi, 0.0, 0.0)
#: the recorded columns, each an array of one value per sample
COLUMNS = ("time", "theta", "alpha", "theta_true", "alpha_true", "theta_ref", "tau_d", "Vm", "du", "mode",
           "qp_status", "cost", *SLACK_NAMES, "solve_time")
_STEPPED = tuple(c for c in COLUMNS if c not in ("time", "theta_ref", "tau_d"))  # the rest is known up front


def ihmpc_controller(params: PendulumParameters, x0=HANGING, **options) -> PendulumController:
    """The IHMPC controller block for a run from ``x0``: it starts in balance mode when
    |alpha0| < 30 deg, else in swing-up.  ``options`` go to ``PendulumController`` (``tuning``,
    ``swing``, ``terminal``, ``start_mode``)."""
    options.setdefault("start_mode", BALANCE if abs(wrap_angle(float(x0[1]))) < math.radians(30) else SWING_UP)
    return PendulumController(params, **options)


def simulate(plant_params: PendulumParameters, duration: float, *, controller=None, x0=HANGING,
             theta_ref: Signal | Callable[[float], float] | float = 0.0,
             tau_d: Signal | Callable[[float], float] | float = 0.0,
             mismatch: Mismatch | None = None, substeps: int = 4,
             stop_angle: float | None = None, delay: int = 0) -> dict[str, np.ndarray]:
    """Run ``controller`` against the nonlinear plant for ``duration`` s at the controller's ``dt``.

    ``plant_params`` and ``mismatch`` are the plant's; ``controller`` (default
    ``ihmpc_controller(plant_params, x0)``: the IHMPC on the plant's own model; a name of
    ``ihmpc_fmu.blocks.BLOCK_NAMES``: that block on the plant's own model, the IHMPC's with the
    start mode of ``ihmpc_controller``) is reset first.
    ``x0`` is the plant's initial state [theta, alpha, theta_dot, alpha_dot] (rad, rad/s;
    default hanging at rest, alpha = 0 upright).  ``theta_ref`` (arm set point, rad) and
    ``tau_d`` (disturbance torque on the pendulum, N.m) are numbers, ``Signal``s or functions of
    the time (s).  ``delay``: whole samples the voltage takes to reach the plant (0: the rig's
    Gauss-Seidel loop; 1: what a parallel, Jacobi master does; more: a slow link), the plant
    gets 0 V until the first voltage arrives.  With ``stop_angle`` (rad, for runs that start
    upright) the run ends after the first sample at which |alpha| (true, wrapped) exceeds it: the
    pendulum fell.

    Returns ``COLUMNS`` -> array of one value per sample done (``len(r["time"])`` samples; fewer
    than ``duration / dt`` only after a fall): ``time`` (s) at which the plant was measured,
    ``theta alpha`` (measured) and ``theta_true alpha_true`` (rad), ``theta_ref`` (rad), ``tau_d``
    (N.m), ``Vm`` (V) the controller's output (the plant gets it ``delay`` samples later, for one
    sample), ``du`` = Vm - the previous Vm (0 V before the first), and the controller's ``mode
    qp_status cost``, slacks and ``solve_time`` (s).
    """
    if not isinstance(plant_params, PendulumParameters):
        raise TypeError(f"plant_params must be a PendulumParameters, got {type(plant_params).__name__}")
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (4,) or not np.isfinite(x0).all():
        raise ValueError(f"x0 = {x0.tolist()!r} must be 4 finite numbers [theta, alpha, theta_dot, alpha_dot]")
    if controller is None:
        controller = ihmpc_controller(plant_params, x0)
    elif isinstance(controller, str):
        if controller in ("ihmpc", "ihmpc-hard"):
            terminal = "hard" if controller == "ihmpc-hard" else "slacked"
            controller = ihmpc_controller(plant_params, x0, terminal=terminal)
        else:
            controller = make_block(controller, plant_params)
    dt = _sample_time(controller)
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real) or not math.isfinite(duration):
        raise ValueError(f"duration = {duration!r} must be a finite number of seconds")
    if not duration >= dt:
        raise ValueError(f"duration = {duration!r} s must be at least one sample ({dt:g} s)")
    if isinstance(delay, bool) or not isinstance(delay, numbers.Integral) or delay < 0:
        raise ValueError(f"delay = {delay!r} must be a whole number of samples >= 0")
    if stop_angle is not None and not (isinstance(stop_angle, numbers.Real) and 0 < stop_angle < math.pi):
        raise ValueError(f"stop_angle = {stop_angle!r} rad must be in (0, pi)")
    n = int(round(duration / dt))
    time = np.arange(n) * dt
    ref, dist = _on_grid("theta_ref", theta_ref, time), _on_grid("tau_d", tau_d, time)
    sim = PendulumSimulator(plant_params, x0=x0, dt=dt, mismatch=mismatch, substeps=substeps)
    rec = {k: np.zeros(n) for k in COLUMNS}
    rec["mode"], rec["qp_status"] = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
    rec["time"], rec["theta_ref"], rec["tau_d"] = time, ref, dist
    controller.reset()
    u_last = 0.0
    pending = [0.0] * int(delay)  # voltages on their way to the plant, oldest first
    theta, alpha = sim.measure()
    done = n
    for k in range(n):
        out = controller.step(theta, alpha, ref[k])
        if not isinstance(out, ControllerOutput):
            raise TypeError(f"{type(controller).__name__}.step returned {type(out).__name__}, "
                            "expected an ihmpc_fmu.outputs.ControllerOutput")
        row = (theta, alpha, sim.x[0], sim.x[1], out.Vm, out.Vm - u_last, out.mode, out.qp_status, out.cost,
               *out.slacks(), out.solve_time)
        for key, v in zip(_STEPPED, row, strict=True):
            rec[key][k] = v
        u_last = out.Vm
        pending.append(out.Vm)
        theta, alpha = sim.step(pending.pop(0), dist[k])
        if stop_angle is not None and abs(wrap_angle(sim.x[1])) > stop_angle:
            done = k + 1
            break
    return {key: v[:done] for key, v in rec.items()}


def _sample_time(controller) -> float:
    if not (callable(getattr(controller, "step", None)) and callable(getattr(controller, "reset", None))):
        raise TypeError(f"controller must have .dt, .reset() and .step(theta, alpha, theta_ref), "
                        f"got {type(controller).__name__}")
    dt = getattr(controller, "dt", None)
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"controller.dt = {dt!r} must be its sample time, a finite number of seconds > 0")
    return float(dt)


def _on_grid(name: str, value, time: np.ndarray) -> np.ndarray:
    """The input ``name`` at each sample time."""
    if isinstance(value, Signal):
        return value.evaluate(time)
    if callable(value):
        return np.array([float(value(t)) for t in time])
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} = {value!r} must be a finite number, a Signal or a function of the time (s)")
    return np.full(time.shape, float(value))
