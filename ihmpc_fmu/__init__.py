"""IHMPC controller library (pure Python, no FMI): OPOM model, Problem 1 QP, Kalman filter, LQR baseline,
and the output type every controller block returns."""

from .baseline import LQRBalance
from .estimator import KalmanFilter
from .ihmpc import FALLBACK, IHMPC, INFEASIBLE, MAX_ITER, NUMERICS, SOLVED, Solution
from .opom import OPOM
from .outputs import ControllerOutput
from .tuning import Tuning

__all__ = ["OPOM", "Tuning", "IHMPC", "Solution", "KalmanFilter", "LQRBalance", "ControllerOutput",
           "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK"]
