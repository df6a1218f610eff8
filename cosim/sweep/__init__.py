"""``cosim sweep``: many full co-simulations of one scenario (grid x Monte Carlo), locally or on Dask.

Each *point* is one complete co-simulation of the scenario with ``--set``-style overrides (names
exactly as ``--set`` takes them: ``controller.m``, ``plant.Beq_scale``, ``scenario.duration``,
``signal.theta_ref.amplitude`` ...).  The parts:

:mod:`.spec`       ``--grid`` / ``--random`` syntax, the distributions, the points and their draws
:mod:`.run`        :func:`run_sweep`: every point checked (as ``cosim run`` checks a scenario:
                   cosim.runner.check_parameters) before any runs, then the points not done yet
:mod:`.worker`     one point, in a worker process: the run reduced to its metrics (cosim.metrics,
                   the same function as ``summary.json``'s ``metrics``)
:mod:`.executors`  a local pool of ``--workers`` processes (``spawn``; each loads the FMUs itself),
                   or a Dask distributed cluster (``--scheduler tcp://HOST:PORT``), to which the
                   FMU files are sent (scattered once to every worker, written there to a temporary
                   folder keyed by their SHA-256): no shared file system is needed, only this
                   package installed on the workers
:mod:`.storage`    the output folder: ``sweep.csv`` (one row per point: ``point``, the swept
                   parameters named as given, ``sample``, the metrics of :mod:`cosim.metrics`,
                   ``error``), ``points/*.json`` (one per finished point; a rerun with the same
                   folder skips them), ``sweep.json`` (the settings)
:mod:`.plots`      ``figure7.png`` (like the chapter's Figure 7) and ``robustness.png``
:mod:`.cli`        the ``cosim sweep`` command line

The FMUs are built (in a subprocess) once, up front, in the calling process.  A point whose run
fails is recorded with its error; the sweep goes on.
"""

from __future__ import annotations

from .._lazy import lazy_names
from .cli import register

_HOME = {"SweepResult": ".run", "run_sweep": ".run", "read_sweep_csv": ".storage", "run_point": ".worker",
         **dict.fromkeys(("MAX_POINTS", "Dist", "Point", "make_points", "parse_grid", "parse_random"), ".spec")}

__all__ = ["MAX_POINTS", "Dist", "Point", "SweepResult", "make_points", "parse_grid", "parse_random",
           "read_sweep_csv", "register", "run_point", "run_sweep"]


__getattr__ = lazy_names(__name__, _HOME)  # PEP 562: a name loads its module on first use

from .._callable import make_callable  # noqa: E402  (after the lazy names)

make_callable(__name__, "sweep")  # cosim.sweep(...) is cosim.api.sweep(...)
