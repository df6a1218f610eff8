"""The nonlinear rotary inverted pendulum: parameters, seed Eq. 1, and RotaryPendulum.fmu."""

from .model import Mismatch, PendulumSimulator
from .parameters import PHYSICAL, PendulumParameters

__all__ = ["PHYSICAL", "Mismatch", "PendulumParameters", "PendulumSimulator"]
