"""Co-simulation master for the IHMPC pendulum FMUs, and its command line ``cosim``.

The library, in the style of fmpy: ``import cosim`` gives

======================  ===================================================================
``cosim.build``         the FMUs into a folder (``cosim build``)
``cosim.run``           a scenario through the master: result and summary (``cosim run``)
``cosim.ssp``           an SSP 1.0 archive of a scenario (``cosim ssp``)
``cosim.sweep``         one co-simulation per point of a grid x Monte Carlo (``cosim sweep``)
``cosim.study``         a study: the domain of attraction (``cosim study domain``)
``cosim.bench``         the benchmark against other masters (``cosim bench``)
``cosim.bridge``        the controller FMU against a rig in real time (``cosim bridge``)
``cosim.emulate``       the plant FMU as a rig on UDP (``cosim emulate``)
``cosim.scenarios``     the shipped scenarios; ``cosim.load_scenario`` one of them
``cosim.RunError``      raised by ``cosim.run`` for a failed run (``UserError``, ``BuildError``,
                        ``SimulationError``: the other errors)
``cosim.Progress``      the events a ``progress=`` callback receives
======================  ===================================================================

Each function takes the command's options as keyword arguments (:mod:`cosim.api`).  This package
imports nothing itself: each name is imported when first used (``cosim --help`` and the FMU
builders stay light)."""

from __future__ import annotations

import importlib

__version__ = "0.1.0"  # the distribution's (pyproject.toml); tests/cosim/test_api.py checks they agree

_API = ("build", "run", "ssp", "sweep", "study", "bench", "bridge", "emulate", "scenarios", "load_scenario",
        "RunError")
_ELSEWHERE = {"UserError": "cosim.errors", "BuildError": "cosim.errors", "SimulationError": "cosim.errors",
              "Progress": "cosim.progress"}

__all__ = ["__version__", *_API, *_ELSEWHERE]


_MODULES = ("ssp", "sweep", "bench", "bridge")  # subpackages too: callable as the function (cosim._callable)


def __getattr__(name: str):
    if name in _MODULES:
        return importlib.import_module(f"cosim.{name}")
    if name in _API:
        return getattr(importlib.import_module("cosim.api"), name)
    if name in _ELSEWHERE:
        return getattr(importlib.import_module(_ELSEWHERE[name]), name)
    if name == "api":
        return importlib.import_module("cosim.api")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API, *_ELSEWHERE, "api"])
