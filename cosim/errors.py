"""Exceptions of the co-simulation master.

``UserError``: something the user asked for is wrong (a path, a name, a value); the CLI prints
it in one line and exits with code 2.  ``SimulationError``: an FMU (or a plant backend) failed
while the system was being initialized or stepped; it names the instance, the call or variable
and the simulated time, and the CLI exits with code 1 after writing the results recorded so far.
``BuildError`` (:mod:`fmukit`'s, the one of every builder): an FMU could not be built (no
compiler, a compiler error: its message); exit code 1.
"""

from __future__ import annotations

import difflib

from fmukit.build import BuildError

__all__ = ["BuildError", "SimulationError", "UserError", "did_you_mean"]


class UserError(Exception):
    """An error in what the user asked for: reported in one line, exit code 2."""


class SimulationError(Exception):
    """A unit (FMU or backend) failed during initialization or a step."""

    def __init__(self, instance: str, call: str, time: float, detail: str = "", variable: str | None = None):
        self.instance, self.call, self.time, self.detail, self.variable = instance, call, time, detail, variable
        what = call if variable is None else f"{call}({variable})"
        msg = f"{instance}: {what} failed at t = {time:.6g} s"
        if detail:
            msg += f": {detail}"
        super().__init__(msg)


def did_you_mean(name: str, choices) -> str:
    """`` (did you mean 'x'?)`` or an empty string."""
    choices = list(choices)
    close = difflib.get_close_matches(name, choices, n=3, cutoff=0.6)
    if not close and len(name) >= 2:
        low = name.lower()
        close = [c for c in choices if len(c) >= 2 and (low.startswith(c.lower()) or c.lower().startswith(low))][:3]
    if not close:
        return ""
    return " (did you mean " + ", ".join(repr(c) for c in close) + "?)"
