"""What a run recorded: :class:`Result`, on the communication points of :func:`communication_points`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import SimulationError


@dataclass
class Result:
    """What a run recorded (``data[:n_rows]`` are valid), plus timing and the error if any."""

    columns: list[str]
    refs: list[str]
    time: np.ndarray
    data: np.ndarray
    n_rows: int = 0
    step: float = 0.002
    order: str = "gauss-seidel"
    error: SimulationError | None = None
    interrupted: bool = False
    step_times: dict[str, np.ndarray] = field(default_factory=dict)
    wall_time: float = 0.0
    setup_time: float = 0.0
    loop_time: float = 0.0
    clock: object | None = None  # the pacing clock of a real-time run (its overrun counts)
    stopped: BaseException | None = None  # the RunStopped that ended the run, if one did
    loop: str = "python"  # which step loop ran: "c" (cosim/fastloop.py) or "python"

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time[: self.n_rows]
        return self.data[: self.n_rows, self.columns.index(name)]

    def __contains__(self, name: str) -> bool:
        return name == "time" or name in self.columns

    @property
    def sim_time(self) -> float:
        """Simulated seconds completed."""
        return self.n_rows * self.step

    def as_dict(self) -> dict[str, np.ndarray]:
        return {"time": self["time"], **{c: self[c] for c in self.columns}}


def communication_points(t0: float, h: float, n: int) -> np.ndarray:
    """t_k = t0 + k h, k = 0 .. n-1, computed in integer nanoseconds when t0 and h are whole
    nanoseconds (as libcosim does), so each t_k is the double nearest to the exact decimal time
    and no round-off accumulates; else t0 + k * h."""
    h_ns, t0_ns = round(h * 1e9), round(t0 * 1e9)
    if h_ns > 0 and abs(h_ns * 1e-9 - h) <= 1e-12 * h and abs(t0_ns * 1e-9 - t0) <= 1e-12 * max(1.0, abs(t0)):
        return (t0_ns + h_ns * np.arange(n, dtype=np.int64)) / 1e9
    return t0 + h * np.arange(n)
