"""Stop requests: SIGINT, SIGTERM and SIGHUP become a flag that a run polls between steps.

Imports nothing but :mod:`signal` at first: the ``cosim`` entry point installs :class:`EarlyStop`
before anything else is loaded."""

from __future__ import annotations

import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: the terminal or ssh session closed


class StopRequest:
    """A stop flag set by SIGINT/SIGTERM.  The handler only records the signal: the master polls
    the flag once per step, so the interrupt never lands inside an FMU (the Python controller
    FMU runs in this interpreter) nor in the middle of writing the results.  ``flag`` is the same
    flag as a C int, which the master's C loop reads before each step."""

    def __init__(self):
        import ctypes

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

    def as_keyboard_interrupt(self) -> dict:
        """For a command that has no stop request of its own (a build): from now on each stop
        signal this one handles raises KeyboardInterrupt, as SIGINT does, so the command's
        ``finally`` clauses run and its builder process is stopped; no moment at the signal's
        default lies between the two handlers.  Returns the handlers from before this one's, for
        :func:`restore_handlers`."""
        old, self._old = self._old, {}
        for s in old:
            signal.signal(s, signal.default_int_handler)
        return old


class EarlyStop:
    """Stop signals recorded while the command line loads its modules, then handed over to the
    command's :class:`StopRequest` (:meth:`hand_over`), so that none is lost nor kills the process."""

    def __init__(self):
        self.pending: list[int] = []
        self.original: dict = {}

    def _record(self, signum, _frame) -> None:
        self.pending.append(signum)

    def install(self) -> EarlyStop:
        self.original = replace_handlers(self._record, STOP_SIGNALS)
        return self

    def ignore_from_now(self) -> None:
        """The command has finished (its exit code is decided): a stop signal during the
        interpreter's shutdown changes nothing, rather than killing the process."""
        for s in self.original:
            signal.signal(s, signal.SIG_IGN)

    def hand_over(self, stop: StopRequest) -> None:
        """``stop`` (just installed) gets the signals received so far, and restores the handlers
        from before this one's when it is done."""
        stop._old = {s: self.original.get(s, h) for s, h in stop._old.items()}
        for s in self.pending:
            stop._handler(s, None)


def replace_handlers(handler, signals) -> dict:
    """``handler`` for each of ``signals``, but SIGINT and SIGHUP stay ignored when whoever started
    us ignores them (a shell's background job, nohup: the terminal's signals are not for us);
    SIGTERM, the request to stop of kill, timeout and service managers, is always handled.  Outside
    the main thread (main() called from a thread) signals stay as they are.  Returns the handlers
    replaced, for :func:`restore_handlers`."""
    old = {}
    for s in signals:
        if s != signal.SIGTERM and signal.getsignal(s) is signal.SIG_IGN:
            continue
        try:
            old[s] = signal.signal(s, handler)
        except ValueError:
            break
    return old


def restore_handlers(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h)
