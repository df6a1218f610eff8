"""A tiny progress bar on stderr (no dependency)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``bar(k, n)`` redraws ``[#####.....]  42% 12.3/30.0 s  rtf 2.1`` in place on a terminal;
    on a non-terminal stream it prints a line every 10 %."""

    def __init__(self, label: str = "", step: float = 0.002, stream=None, width: int = 30):
        self.stream = stream if stream is not None else sys.stderr
        self.label, self.step, self.width = label, step, width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._t0 = time.perf_counter()
        self._last_decile = -1
        self._first = None

    def __call__(self, k: int, n: int) -> None:
        if self._first is None:  # time from the first report (the loop), not from loading the FMUs
            self._first = (time.perf_counter(), k)
        frac = k / n if n else 1.0
        elapsed = time.perf_counter() - self._first[0]
        done = k - self._first[1]
        rtf = (done * self.step / elapsed) if elapsed > 0 and done > 0 else 0.0
        self.show(frac, f"{k * self.step:7.2f}/{n * self.step:.2f} s  rtf {rtf:5.2f}")

    def show(self, frac: float, detail: str) -> None:
        """Draw the bar at fraction ``frac`` followed by ``detail``."""
        text = f"{self.label} [{'#' * int(frac * self.width):<{self.width}}] {frac * 100:5.1f}% {detail}"
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(text + "\n")
                self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
