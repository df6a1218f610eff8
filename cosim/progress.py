"""The progress bar of ``cosim run`` (and ``cosim sweep``) on stderr, drawn by tqdm."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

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
        if decile != self._last_decile:
            self._last_decile = decile
            line = tqdm.format_meter(100.0 * frac, 100.0, time.perf_counter() - self._t0, ncols=self._ncols,
                                     prefix=self.label, ascii=".#", bar_format=_FORMAT, unit=detail)
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        self._bar.close()
