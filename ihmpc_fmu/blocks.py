"""One controller-block interface for the IHMPC and its baselines, and a registry of them by name.

A *controller block* is what a loop steps once a sample (``cosim.closed_loop.simulate``, the
controller FMU, the studies): :class:`ControllerBlock`.  A *balance law* is a block the
supervisor of ``PendulumController`` can hand the pendulum to at the catch: :class:`BalanceLaw`.

| name | block | balance law |
|---|---|---|
| ``ihmpc`` | ``PendulumController`` (supervisor + IHMPC, Problem 1) | ``IHMPCBalance`` |
| ``ihmpc-hard`` | the same with ``terminal="hard"`` | ``IHMPCBalance(terminal="hard")`` |
| ``lqmpc`` | ``LQMPCBalance`` (condensed LQ-MPC + steady-state Kalman filter) | itself |
| ``lqr`` | ``LQRBalance`` (Quanser-style LQR) | itself |
"""

from __future__ import annotations

import inspect
from typing import Protocol, runtime_checkable

from plant_fmu.parameters import PendulumParameters

from .baseline import LQRBalance
from .controller import IHMPCBalance, PendulumController
from .lqmpc import LQMPCBalance
from .outputs import BALANCE, ControllerOutput
from .tuning import Tuning

__all__ = ["ControllerBlock", "BalanceLaw", "BLOCK_NAMES", "BALANCE_LAWS", "make_block", "balance_law", "law_limits"]

BLOCK_NAMES = ("ihmpc", "ihmpc-hard", "lqmpc", "lqr")
#: the balance laws the controller FMU's ``balance`` parameter chooses from
BALANCE_LAWS = ("ihmpc", "lqmpc", "lqr")


@runtime_checkable
class ControllerBlock(Protocol):
    """What a loop needs of a controller: ``dt`` its sample time (s), ``reset()`` back to the start,
    ``step(theta, alpha, theta_ref)`` one sample (measured angles and arm set point, rad) returning a
    ``ControllerOutput`` (``.Vm`` the voltage to hold until the next sample, V; mode, slacks and
    solver report, zeros where the block has none)."""

    dt: float

    def reset(self) -> None: ...

    def step(self, theta: float, alpha: float, theta_ref: float) -> ControllerOutput: ...


@runtime_checkable
class BalanceLaw(ControllerBlock, Protocol):
    """A block ``PendulumController`` can balance with: also ``u`` (the input held, V),
    ``hand_over(z, u)`` (take over at state ``z = [theta, alpha, theta_dot, alpha_dot]``, rad and
    rad/s, with ``u`` held), ``coast()`` (a sample without a measurement), ``snapshot()`` /
    ``restore(snap)`` (its state between samples, for FMU get/set state), and
    ``step(..., timings=None)`` filling ``timings["estimator"]``, ``["qp"]`` (s)."""

    u: float

    def hand_over(self, z, u: float) -> None: ...

    def coast(self) -> None: ...

    def snapshot(self) -> dict: ...

    def restore(self, snap: dict) -> None: ...


def _check_options(name: str, cls, options: dict, fixed=()) -> None:
    accepted = [p for p in inspect.signature(cls).parameters if p not in ("params", "p", *fixed)]
    for key in options:
        if key not in accepted:
            raise ValueError(f"controller block {name!r} has no option {key!r}; it takes {', '.join(accepted)}")


def make_block(name: str, params: PendulumParameters, **options) -> ControllerBlock:
    """The controller block ``name`` (one of :data:`BLOCK_NAMES`) on the model ``params``.

    ``options`` go to its class: ``ihmpc``, ``ihmpc-hard``: ``PendulumController`` (``tuning``,
    ``swing``, ``start_mode``, default ``BALANCE``: the pendulum starts near upright, ``bounds``);
    ``lqmpc``: ``LQMPCBalance`` (``dt``, ``horizon``, ``Qy``, ``R``, ``du_max``, ``u_max``, ``Qk``,
    ``Rk``, ``max_bad_samples``); ``lqr``: ``LQRBalance`` (``dt``, ``Q``, ``R``, ``v_max``, ``wc``,
    ``max_bad_samples``).  An unknown name or
    option is a ValueError naming it."""
    if not isinstance(params, PendulumParameters):
        raise ValueError(f"params must be a PendulumParameters (e.g. PendulumParameters.preset()), got {params!r}")
    if name in ("ihmpc", "ihmpc-hard"):
        _check_options(name, PendulumController, options, fixed=("terminal", "balance"))
        options.setdefault("start_mode", BALANCE)
        return PendulumController(params, terminal="hard" if name == "ihmpc-hard" else "slacked", **options)
    if name == "lqmpc":
        _check_options(name, LQMPCBalance, options)
        return LQMPCBalance(params, **options)
    if name == "lqr":
        _check_options(name, LQRBalance, options)
        return LQRBalance(params, **options)
    raise ValueError(f"unknown controller block {name!r}; choose one of {', '.join(BLOCK_NAMES)}")


def law_limits(name: str, du_max: float, u_min: float, u_max: float) -> tuple[float | None, float, float]:
    """``(du_max, u_min, u_max)`` (V) the balance law ``name`` holds given the controller's limits: the
    IHMPC's are those; the baselines' voltage limit is symmetric, ``|u| <= min(-u_min, u_max)``, and
    the LQR has no move limit (``du_max`` None)."""
    if name == "ihmpc":
        return du_max, u_min, u_max
    lim = min(-u_min, u_max)
    return (None if name == "lqr" else du_max), -lim, lim


def balance_law(name: str, params: PendulumParameters, tuning: Tuning, terminal: str = "slacked") -> BalanceLaw:
    """The balance law ``name`` (one of :data:`BALANCE_LAWS`) for a ``PendulumController`` with ``tuning``:
    the baselines take its sample time and limits (``|u| <= min(-u_min, u_max)``, ``|du| <= du_max`` for
    the LQ-MPC), the LQ-MPC also the Kalman ``Rk``; their weights are their own (the LQ-MPC's the peer's,
    Qy = diag(1, 600), R = 0.098, whatever the IHMPC's); ``terminal`` is the IHMPC's."""
    if name == "ihmpc":
        return IHMPCBalance(params, tuning, terminal)
    if name not in BALANCE_LAWS:
        raise ValueError(f"parameter 'balance' = {name!r} must be one of {', '.join(BALANCE_LAWS)}")
    du_max, u_min, u_max = law_limits(name, float(tuning.du_max[0]), float(tuning.u_min[0]), float(tuning.u_max[0]))
    if not u_max > 0:
        raise ValueError(f"balance law {name!r} needs u_min < 0 < u_max (its limit is |u| <= min(-u_min, u_max)), "
                         f"got u_min = {tuning.u_min[0]:g} V, u_max = {tuning.u_max[0]:g} V")
    if name == "lqr":
        return LQRBalance(params, tuning.dt, v_max=u_max)
    return LQMPCBalance(params, tuning.dt, du_max=du_max, u_max=u_max, Rk=tuning.Rk)
