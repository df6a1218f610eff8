"""IHMPC controller library (pure Python, no FMI): OPOM model, Problem 1 QP, Kalman filter, LQR baseline,
the controller blocks and the output type every controller block returns.

The blocks (:func:`make_block` by name, ``"ihmpc"``, ``"ihmpc-hard"``, ``"lqmpc"``, ``"lqr"``):
:class:`PendulumController` (swing-up supervisor + balance law, what the FMUs run),
:class:`IHMPCBalance`, :class:`LQMPCBalance`, :class:`LQRBalance`; :func:`balance_law` one balance law.

The names below load their module on first use (PEP 562), so that a process which needs one small
module of the package (``ihmpc_fmu.outputs``: the mode codes) does not import scipy and the QP solvers."""

from __future__ import annotations

import importlib

_HOME = {"LQRBalance": "baseline", "KalmanFilter": "estimator", "OPOM": "opom", "ControllerOutput": "outputs",
         "Tuning": "tuning", **dict.fromkeys(("FALLBACK", "IHMPC", "INFEASIBLE", "MAX_ITER", "NUMERICS", "SOLVED",
                                              "Solution"), "ihmpc"),
         "PendulumController": "controller", "IHMPCBalance": "controller", "LQMPCBalance": "lqmpc",
         **dict.fromkeys(("make_block", "balance_law", "BLOCK_NAMES", "BALANCE_LAWS", "ControllerBlock",
                          "BalanceLaw"), "blocks")}

__all__ = ["OPOM", "Tuning", "IHMPC", "Solution", "KalmanFilter", "LQRBalance", "ControllerOutput",
           "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK", "PendulumController", "IHMPCBalance",
           "LQMPCBalance", "make_block", "balance_law", "BLOCK_NAMES", "BALANCE_LAWS", "ControllerBlock", "BalanceLaw"]


def __getattr__(name: str):
    if name in _HOME:
        value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
