"""``python tests/pause_at.py POINT ARGS...``: ``cosim ARGS`` that waits at POINT until it is asked to stop,
so that the signal tests signal at a known moment (a test-only mechanism: the product code has no hook).

POINT: ``start`` (the entry point's handlers installed, nothing else loaded), ``loading`` (the FMUs
loaded, before the first step) or ``writing`` (result.csv written, before summary.json).  At the
point it prints ``cosim: test pause at POINT`` on stderr and waits, up to 10 min, for a stop request.
"""

import sys
import time

if sys.path and sys.path[0].rstrip("/").endswith("tests"):
    sys.path.pop(0)  # this folder: its package-named test folders are not the packages

POINT, ARGS = sys.argv[1], sys.argv[2:]

from cosim import entry  # noqa: E402 - first, as `python -m cosim` does: it installs the early handlers


def pause(stopped) -> None:
    print(f"cosim: test pause at {POINT}", file=sys.stderr, flush=True)
    deadline = time.monotonic() + 600.0
    while not stopped() and time.monotonic() < deadline:
        time.sleep(0.01)


def _pause_before_the_run() -> None:
    from cosim import runner

    build = runner.build_master

    def build_master(*args, **kwargs):
        master = build(*args, **kwargs)
        run = master.run

        def paused_run(duration, *a, stop=None, **kw):
            pause(stop)
            return run(duration, *a, stop=stop, **kw)

        master.run = paused_run
        return master

    runner.build_master = build_master


def _pause_after_the_csv() -> None:
    from cosim import runner, stopping

    requests = []
    install = stopping.StopRequest.install

    def recording_install(self):
        requests.append(self)
        return install(self)

    stopping.StopRequest.install = recording_install
    write = runner.write_csv

    def write_csv(*args, **kwargs):
        path = write(*args, **kwargs)
        pause(requests[-1])
        return path

    runner.write_csv = write_csv


if POINT == "start":
    pause(lambda: bool(entry._EARLY.pending))
elif POINT == "loading":
    _pause_before_the_run()
elif POINT == "writing":
    _pause_after_the_csv()
else:
    sys.exit(f"pause_at.py: unknown point {POINT!r} (start, loading, writing)")
sys.argv = ["cosim", *ARGS]
sys.exit(entry.main())
