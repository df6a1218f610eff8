"""Co-simulation master for the IHMPC pendulum FMUs, and its command line ``cosim``.

The library is :mod:`cosim.api` (``build``, ``run``, ``ssp``, ``scenarios``, ``sweep``, ``bench``,
``bridge``, ``emulate``); :mod:`cosim.cli` parses the command line and calls it.  This package
imports nothing itself: the FMU builders use :mod:`fmukit` without loading the master."""
