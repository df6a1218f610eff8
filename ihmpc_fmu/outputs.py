"""What a controller block tells the loop each sample: its mode codes and the names of its slacks.

Defined once here; the supervisor, the FMUs' variable tables, the metrics and the bridge's log use
these names and codes.
"""

from __future__ import annotations

#: supervisor modes (the ``mode`` output of both controller FMUs)
SWING_UP, BALANCE, FAULT = 0, 1, 2
MODE_NAMES = {SWING_UP: "swing-up", BALANCE: "balance", FAULT: "fault"}

#: the five slacks of Problem 1 (Eqs. 8-10), in the order of the FMU outputs
SLACK_NAMES = ("delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")
