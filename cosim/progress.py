"""Progress of long work: the bars of ``cosim run``, ``cosim sweep`` and ``cosim study`` on stderr (drawn
by tqdm), and the :class:`Progress` events that builds and variants report
(:func:`report`) to the callback of the enclosing :func:`reporting` block: the ``progress`` argument
of :mod:`cosim.api`'s functions, or the CLI's line printer :func:`stderr_lines`."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass

_FORMAT = "{desc} {percentage:5.1f}%|{bar}| {unit}"  # the unit field carries the detail text


class ProgressBar:
    """``bar(k, n)`` shows ``paper  42.0%|#####.......| 12.30/30.00 s  rtf 2.10`` (simulated time
    and real-time factor, timed from the first report: the loop, not the loading of the FMUs).  On a
    terminal tqdm redraws it in place; on another stream (a log, a pipe) it is one line per 10 %."""

    def __init__(self, label: str = "", step: float = 0.002, stream=None, width: int = 30):
        self.stream = stream if stream is not None else sys.stderr
        self.label, self.step, self.width = label, step, width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._t0 = time.perf_counter()
        self._last_decile = -1
        self._first = None
        self._ncols = len(label) + width + 60  # the bar gets `width` columns of them
        from tqdm import tqdm  # here: the progress events (report) are imported by every build

        self._tqdm = tqdm
        self._bar = tqdm(total=100.0, desc=label, file=self.stream, bar_format=_FORMAT, ascii=".#",
                         ncols=self._ncols, mininterval=0.1, disable=not self.tty)

    def __call__(self, k: int, n: int) -> None:
        if self._first is None:
            self._first = (time.perf_counter(), k)
        elapsed = time.perf_counter() - self._first[0]
        done = k - self._first[1]
        rtf = (done * self.step / elapsed) if elapsed > 0 and done > 0 else 0.0
        self.show(k / n if n else 1.0, f"{k * self.step:7.2f}/{n * self.step:.2f} s  rtf {rtf:5.2f}")

    def show(self, frac: float, detail: str) -> None:
        """The bar at fraction ``frac`` (0..1), followed by ``detail``."""
        if self.tty:
            self._bar.unit = detail
            self._bar.update(100.0 * frac - self._bar.n)
            return
        decile = int(frac * 10)
        if decile != self._last_decile and self._last_decile < 10**9:
            self._last_decile = decile
            line = self._tqdm.format_meter(100.0 * frac, 100.0, time.perf_counter() - self._t0, ncols=self._ncols,
                                     prefix=self.label, ascii=".#", bar_format=_FORMAT, unit=detail)
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        self._bar.close()


class CountProgress(ProgressBar):
    """``sweep paper  40.0%|####......| 12/30 points  2 failed  ETA 35 s``: a count of finished work in
    ``unit`` (``points``, ``tasks``).  The ETA is the rate since the first finished item (the workers'
    start-up before it is not work that repeats), over the items still to do; none before the second."""

    def __init__(self, label: str, total: int, unit: str = "points", stream=None, callback=None):
        super().__init__(label, 1.0, stream)
        self.total, self.unit, self.done, self.failed = total, unit, 0, 0
        if callback is None and not isinstance(current(), LinePrinter):
            callback = current()
        self.callback = callback
        if self.callback is not None:  # a caller's callback instead of the bar
            self.tty = False
            self._last_decile = 10**9
        self._first_done: tuple[float, int] | None = None

    def update(self, failed: bool = False, n: int = 1) -> None:
        """``n`` more items finished (``failed``: they failed)."""
        self.done += n
        self.failed += n if failed else 0
        self(self.done, self.total)

    def eta(self) -> float:
        if self.done <= 0:
            return math.nan
        now = time.perf_counter()
        if self._first_done is None:
            self._first_done = (now, self.done)
            return math.nan
        t1, k1 = self._first_done
        rate = (self.done - k1) / (now - t1) if now > t1 and self.done > k1 else 0.0
        return (self.total - self.done) / rate if rate > 0 else math.nan

    def __call__(self, k: int, n: int) -> None:
        self.done = k
        eta = self._last_eta = self.eta()
        eta_text = "ETA    -" if math.isnan(eta) else f"ETA {eta:5.0f} s"
        self.show(k / n if n else 1.0, f"{k}/{n} {self.unit}  {self.failed} failed  {eta_text}")
        if self.callback is not None:
            self.callback(Progress(self.label, k, n, self.unit, f"{self.failed} failed"))


# ---------------------------------------------------------------- progress events (API callbacks)
@dataclass(frozen=True)
class Progress:
    """One progress report of long work, given to the ``progress`` callback of :mod:`cosim.api`.

    ``task``: what is being done (``"build RotaryPendulum.fmu"``, ``"variant"``, ``"sweep paper"``,
    ``"run paper"``); ``done`` of ``total`` (None when not known) in ``unit`` (``"FMUs"``,
    ``"points"``, ``"s"`` of simulated time, ...); ``detail``: one line for a human."""

    task: str
    done: float
    total: float | None
    unit: str
    detail: str = ""


ProgressCallback = Callable[[Progress], None]
_CALLBACK: ContextVar[ProgressCallback | None] = ContextVar("cosim_progress", default=None)


@contextmanager
def reporting(callback: ProgressCallback | None):
    """Within the block, :func:`report` calls go to ``callback`` (None: nowhere)."""
    token = _CALLBACK.set(callback)
    try:
        yield callback
    finally:
        _CALLBACK.reset(token)


def report(task: str, done: float, total: float | None = None, unit: str = "", detail: str = "") -> None:
    """A step of long work (a build, a variant): to the callback of the
    enclosing :func:`reporting` block, if any.  Any code that takes long calls this; it costs nothing
    when nobody listens."""
    cb = _CALLBACK.get()
    if cb is not None:
        cb(Progress(task, done, total, unit, detail))


def current() -> ProgressCallback | None:
    """The callback of the enclosing :func:`reporting` block (None outside one)."""
    return _CALLBACK.get()


class LinePrinter:
    """A callback writing one line per report, ``cosim build: building RotaryPendulum.fmu (0 of 3 FMUs done;
    linux64, win64)``
    (what the CLI shows for builds and variants, where no bar fits).  The bars of the
    CLI draw themselves beside it (a :class:`CountProgress` sends its events only to other callbacks)."""

    def __init__(self, prefix: str = "cosim", stream=None):
        self.prefix, self.stream = prefix, stream

    def __call__(self, p: Progress) -> None:
        s = self.stream if self.stream is not None else sys.stderr
        parts = [f"{p.done:g} of {p.total:g} {p.unit} done"] if p.total else []
        parts += [p.detail] if p.detail else []
        s.write(f"{self.prefix}: {p.task}" + (f" ({'; '.join(parts)})" if parts else "") + "\n")
        s.flush()


def stderr_lines(prefix: str = "cosim", stream=None) -> LinePrinter:
    """A :class:`LinePrinter` on ``stream`` (default stderr)."""
    return LinePrinter(prefix, stream)


class SimTimeProgress:
    """The run's progress (``bar(k, n)`` of the master) as :class:`Progress` events to ``callback``:
    simulated seconds done of the run's, at most every 1 % of the run."""

    def __init__(self, callback: ProgressCallback, label: str, step: float):
        self.callback, self.label, self.step = callback, label, step
        self._last = -1

    def __call__(self, k: int, n: int) -> None:
        pct = (100 * k) // n if n else 100
        if pct != self._last or k == n:
            self._last = pct
            self.callback(Progress(self.label, k * self.step, n * self.step, "s"))

    def close(self) -> None:
        pass
