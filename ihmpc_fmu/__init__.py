"""IHMPC controller library (pure Python, no FMI): OPOM model, Problem 1 QP, Kalman filter, LQR baseline,
the controller blocks and the output type every controller block returns.

The blocks (:func:`make_block` by name, ``"ihmpc"``, ``"ihmpc-hard"``, ``"lqmpc"``, ``"lqr"``):
:class:`PendulumController` (swing-up supervisor + balance law, what the FMUs run),
:class:`IHMPCBalance`, :class:`LQMPCBalance`, :class:`LQRBalance`; :func:`balance_law` one balance law."""

from __future__ import annotations

import importlib

from .baseline import LQRBalance
from .estimator import KalmanFilter
from .ihmpc import FALLBACK, IHMPC, INFEASIBLE, MAX_ITER, NUMERICS, SOLVED, Solution
from .opom import OPOM
from .outputs import ControllerOutput
from .tuning import Tuning

# imported when first used: the blocks pull in the supervisor, the LQ-MPC and their solvers
_LAZY = {"PendulumController": "ihmpc_fmu.controller", "IHMPCBalance": "ihmpc_fmu.controller",
         "LQMPCBalance": "ihmpc_fmu.lqmpc", "make_block": "ihmpc_fmu.blocks", "balance_law": "ihmpc_fmu.blocks",
         "BLOCK_NAMES": "ihmpc_fmu.blocks", "BALANCE_LAWS": "ihmpc_fmu.blocks", "ControllerBlock": "ihmpc_fmu.blocks",
         "BalanceLaw": "ihmpc_fmu.blocks"}

__all__ = ["OPOM", "Tuning", "IHMPC", "Solution", "KalmanFilter", "LQRBalance", "ControllerOutput",
           "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
