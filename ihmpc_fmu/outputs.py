"""What a controller block tells the loop each sample: its output type, mode codes and slack names.

Defined once here; the controller blocks (``PendulumController``, ``LQRBalance``), the supervisor,
the FMUs' variable tables, the loops, the metrics and the bridge's log use these names and codes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: supervisor modes (the ``mode`` output of both controller FMUs)
SWING_UP, BALANCE, FAULT = 0, 1, 2
MODE_NAMES = {SWING_UP: "swing-up", BALANCE: "balance", FAULT: "fault"}

#: the five slacks of Problem 1 (Eqs. 8-10), in the order of the FMU outputs
SLACK_NAMES = ("delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")

#: ``qp_status`` of a sample on which no QP was solved (swing-up, fault, held input, a block without a QP);
#: the slacks, cost and iterations are then 0
QP_NOT_RUN = -1

#: the ``fault`` text of a balance sample whose set point was beyond ``Tuning.theta_max`` (the arm's
#: travel) and was clamped to it; the input is not held
SETPOINT_CLAMPED = "set point beyond theta_max (the arm's travel): clamped to it"


@dataclass
class ControllerOutput:
    """What a controller block reports each sample (SI units).

    ``Vm`` voltage to hold until the next sample, V; ``mode`` one of SWING_UP, BALANCE, FAULT;
    ``delta_y`` (2, rad), ``delta_un`` (2), ``delta_i`` (1) the slacks of Problem 1, Eqs. 8-10
    (``slacks()`` gives them in ``SLACK_NAMES`` order); ``cost`` the QP's optimum; ``qp_status``
    the solver's status (0 solved, ``QP_NOT_RUN``); ``qp_iterations``; ``solve_time`` s;
    ``fault`` why the input is held or ramped to 0 (or ``SETPOINT_CLAMPED``), else empty.
    """

    Vm: float = 0.0
    mode: int = SWING_UP
    delta_y: np.ndarray = field(default_factory=lambda: np.zeros(2))
    delta_un: np.ndarray = field(default_factory=lambda: np.zeros(2))
    delta_i: np.ndarray = field(default_factory=lambda: np.zeros(1))
    cost: float = 0.0
    qp_status: int = QP_NOT_RUN
    qp_iterations: int = 0
    solve_time: float = 0.0
    fault: str = ""

    def slacks(self) -> tuple[float, float, float, float, float]:
        """The five slacks as numbers, in ``SLACK_NAMES`` order."""
        return (float(self.delta_y[0]), float(self.delta_y[1]), float(self.delta_un[0]),
                float(self.delta_un[1]), float(self.delta_i[0]))
