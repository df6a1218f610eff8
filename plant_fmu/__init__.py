"""The nonlinear rotary inverted pendulum: parameters and presets (``parameters``), seed Eq. 1 in
Python (``model``: ``PendulumSimulator``, ``Mismatch``), and RotaryPendulum.fmu (``build``).

Only the parameters are imported here: the controller (and its FMU) needs them, not the simulator."""

from .parameters import PHYSICAL, PendulumParameters

__all__ = ["PHYSICAL", "PendulumParameters"]
