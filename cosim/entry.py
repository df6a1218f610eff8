"""The ``cosim`` command's entry point.  Its first statements install the stop-signal handlers,
before the command line imports its modules (numpy, fmpy: a few hundred ms): a SIGINT, SIGTERM or
SIGHUP at any moment after this module starts is a stop request, exit 130 with the one line of
every other moment, never a kill by the signal nor a traceback (:mod:`cosim.stopping`: an ignored
SIGINT or SIGHUP stays ignored, as under ``nohup``; SIGTERM always stops).  The window before,
the interpreter's own start-up, is measured in docs/cosim.md."""

from .stopping import EarlyStop

_EARLY = EarlyStop().install()


def main() -> int:
    try:
        from .cli import main as cli_main

        return cli_main(early=_EARLY)
    finally:
        _EARLY.ignore_from_now()
