"""Studies on top of the sweep machinery: ``cosim study NAME``.

:mod:`.domain`         the domain-of-attraction study: the controllers, the grid, one point's run
                       and its classification (:func:`~.domain.classify`)
:mod:`.domain_run`     :func:`run_domain`: the tasks on the sweep's executors (local pool or Dask), resume
:mod:`.domain_report`  its files: ``domain.csv``, ``domain.json``, ``domain.md`` and the figures
:mod:`.cli`            the ``cosim study`` command line
"""

from __future__ import annotations

from .._lazy import lazy_names
from .cli import register

_HOME = {"BLOCKS": ".controllers", "DomainSettings": ".domain", "Outcome": ".domain", "classify": ".domain",
         "DomainResult": ".domain_run", "run_domain": ".domain_run"}

__all__ = ["BLOCKS", "DomainResult", "DomainSettings", "Outcome", "classify", "register", "run_domain"]


__getattr__ = lazy_names(__name__, _HOME)  # PEP 562: a name loads its module on first use
