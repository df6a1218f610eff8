"""IHMPC controller library (pure Python, no FMI): OPOM model, Problem 1 QP, Kalman filter, LQR baseline."""

from .baseline import LQRBalance
from .estimator import KalmanFilter
from .ihmpc import FALLBACK, IHMPC, INFEASIBLE, MAX_ITER, NUMERICS, SOLVED, Solution
from .opom import OPOM
from .tuning import Tuning

__all__ = ["OPOM", "Tuning", "IHMPC", "Solution", "KalmanFilter", "LQRBalance",
           "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK"]
