"""Stop requests: SIGINT, SIGTERM and SIGHUP become a flag that a run polls between steps."""

from __future__ import annotations

import ctypes
import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: the terminal or ssh session closed


class StopRequest:
    """A stop flag set by SIGINT/SIGTERM.  The handler only records the signal: the master polls
    the flag once per step, so the interrupt never lands inside an FMU (the Python controller
    FMU runs in this interpreter) nor in the middle of writing the results.  ``flag`` is the same
    flag as a C int, which the master's C loop reads before each step."""

    def __init__(self):
        self.signal: str | None = None
        self.flag = ctypes.c_int(0)
        self._old: dict = {}

    def __call__(self) -> bool:
        return self.signal is not None

    def _handler(self, signum, _frame) -> None:
        if self.signal is None:  # the first one is the reason
            self.signal = signal.Signals(signum).name
        self.flag.value = 1

    def install(self) -> StopRequest:
        self._old = replace_handlers(self._handler, STOP_SIGNALS)
        return self

    def restore(self) -> None:
        restore_handlers(self._old)
        self._old = {}


def replace_handlers(handler, signals) -> dict:
    """``handler`` for each of ``signals`` not ignored by whoever started us (nohup, a background
    job); outside the main thread (main() called from a thread) signals stay as they are.  Returns
    the handlers replaced, for :func:`restore_handlers`."""
    old = {}
    for s in signals:
        if signal.getsignal(s) is signal.SIG_IGN:
            continue
        try:
            old[s] = signal.signal(s, handler)
        except ValueError:
            break
    return old


def restore_handlers(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h)


def interrupt_on_stop_signals() -> dict:
    """SIGTERM and SIGHUP raise KeyboardInterrupt, as SIGINT does, in a command that has no stop
    request of its own (a build): its ``finally`` clauses run, its builder process is stopped.
    Returns the handlers replaced, for :func:`restore_handlers`."""
    return replace_handlers(signal.default_int_handler, [s for s in STOP_SIGNALS if s != signal.SIGINT])
