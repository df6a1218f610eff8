"""The loop without FMUs: the controller against the Python reference plant (seed Eq. 1).

For tests and quick studies.  Gauss-Seidel like the rig: at each sample the plant is measured,
the controller computes the voltage, and the plant advances one step with it held.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np

from plant_fmu.model import Mismatch, PendulumSimulator
from plant_fmu.parameters import PendulumParameters

from .controller import PendulumController
from .supervisor import BALANCE, SWING_UP, SwingUpSettings
from .tuning import Tuning

Signal = Callable[[float], float]


def square_wave(amplitude: float, period: float, start: float = 0.0, offset: float = 0.0) -> Signal:
    """``offset`` until ``start``, then ``offset + amplitude``, ``offset - amplitude``, ... each
    half ``period`` (units of ``amplitude``; times in s)."""
    if not period > 0:
        raise ValueError(f"square wave period = {period!r} s must be > 0")

    def signal(t: float) -> float:
        if t < start:
            return offset
        half = int((t - start) // (period / 2.0))
        return offset + (amplitude if half % 2 == 0 else -amplitude)

    return signal


def pulses(amplitude: float, times, width: float) -> Signal:
    """Rectangular pulses of ``amplitude`` starting at each of ``times`` (s), ``width`` s long."""
    times = list(times)

    def signal(t: float) -> float:
        return amplitude if any(t0 <= t < t0 + width for t0 in times) else 0.0

    return signal


def _as_signal(value) -> Signal:
    if callable(value):
        return value
    v = float(value)
    return lambda t: v


def simulate(params: PendulumParameters, duration: float, *, tuning: Tuning | None = None,
             swing: SwingUpSettings | None = None, x0=(0.0, math.pi, 0.0, 0.0),
             theta_ref: Signal | float = 0.0, tau_d: Signal | float = 0.0,
             plant: PendulumParameters | None = None, mismatch: Mismatch | None = None,
             start_mode: int | None = None, terminal: str = "slacked", substeps: int = 4,
             controller: PendulumController | None = None) -> dict[str, np.ndarray]:
    """Run the controller against the nonlinear plant for ``duration`` s.

    ``params`` is the controller's model; ``plant`` (default ``params``) and ``mismatch`` are
    the plant's.  ``x0`` is the plant's initial state [theta, alpha, theta_dot, alpha_dot]
    (default hanging at rest).  ``start_mode`` defaults to balance when |alpha0| < 30 deg.
    Returns arrays keyed ``time theta alpha theta_true alpha_true theta_ref tau_d Vm du mode
    qp_status cost delta_y_theta delta_y_alpha delta_un_1 delta_un_2 delta_i solve_time``.
    """
    tuning = tuning if tuning is not None else Tuning()
    dt = tuning.dt
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real) or not math.isfinite(duration):
        raise ValueError(f"duration = {duration!r} must be a finite number of seconds")
    if not duration >= dt:
        raise ValueError(f"duration = {duration!r} s must be at least one sample ({dt:g} s)")
    if start_mode is None:
        start_mode = BALANCE if abs(x0[1]) < math.radians(30) else SWING_UP
    if controller is None:
        controller = PendulumController(params, tuning, swing, start_mode=start_mode, terminal=terminal)
    sim = PendulumSimulator(plant or params, x0=x0, dt=dt, mismatch=mismatch, substeps=substeps)
    ref, dist = _as_signal(theta_ref), _as_signal(tau_d)
    n = int(round(duration / dt))
    keys = ("time theta alpha theta_true alpha_true theta_ref tau_d Vm du mode qp_status cost "
            "delta_y_theta delta_y_alpha delta_un_1 delta_un_2 delta_i solve_time").split()
    rec = {k: np.zeros(n) for k in keys}
    u_last = controller.u
    theta, alpha = sim.measure()
    for k in range(n):
        t = k * dt
        r, w = ref(t), dist(t)
        out = controller.step(theta, alpha, r)
        row = (t, theta, alpha, sim.x[0], sim.x[1], r, w, out.Vm, out.Vm - u_last, out.mode, out.qp_status,
               out.cost, out.delta_y[0], out.delta_y[1], out.delta_un[0], out.delta_un[1], out.delta_i[0],
               out.solve_time)
        for key, v in zip(keys, row, strict=True):
            rec[key][k] = v
        u_last = out.Vm
        theta, alpha = sim.step(out.Vm, w)
    return rec
