"""Studies on top of the sweep machinery: ``cosim study NAME``.

:mod:`.domain`         the domain-of-attraction study: the controllers, the grid, one point's run
                       and its classification (:func:`~.domain.classify`)
:mod:`.domain_run`     :func:`run_domain`: the tasks on the sweep's executors (local pool or Dask), resume
:mod:`.domain_report`  its files: ``domain.csv``, ``domain.json``, ``domain.md`` and the figures
:mod:`.cli`            the ``cosim study`` command line
"""

from __future__ import annotations

from .cli import register

_HOME = {"BLOCKS": ".controllers", "DomainSettings": ".domain", "Outcome": ".domain", "classify": ".domain",
         "DomainResult": ".domain_run", "run_domain": ".domain_run"}

__all__ = ["BLOCKS", "DomainResult", "DomainSettings", "Outcome", "classify", "register", "run_domain"]


def __getattr__(name: str):  # PEP 562: a name loads its module on first use (``cosim --help`` loads none)
    import importlib

    if name in _HOME:
        value = getattr(importlib.import_module(_HOME[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
