"""``cosim bench``: our master against libcosim, fmpy.ssp and ecos on the same FMUs.

What is timed (each engine in its own fresh process, pinned to one CPU, with the controller FMU's
Python imports - numpy, scipy, piqp, daqp, python-control - done before the clock starts, so that no
engine pays them; a cold first load of the controller FMU costs about a second more):

``ours``          our master (``cosim.master``, no file writing) on the scenario as it is: its
                  time signals (square-wave set point, disturbance pulses), Gauss-Seidel order.
                  ``rtf`` = simulated s / wall s of the stepping loop; ``rtf_total`` includes
                  loading and initializing the FMUs.
``ours_lean``     the same with only ``theta alpha theta_ref Vm mode`` recorded (what a sweep needs).
``ours_ssp``      our master on the system the SSP can express (``cosim.ssp.ssp_equivalent``:
                  every time signal constant at its start value, Jacobi order).  This is the like-
                  for-like reference of the engines below.
``libcosim``      libcosimpy (Open Simulation Platform's C++ engine) running the SSP written by
                  ``cosim ssp`` (``CosimExecution.from_ssp_file`` + ``simulate_until``), in a process
                  with :func:`cosim.ssp.python_fmu_host_env` for the pythonfmu controller.
``fmpy_ssp``      ``fmpy.ssp.simulation.simulate_ssp`` on the same SSP (parameters from its bindings).
``ecos``          ecospy (the ecos C++ engine, ``EcosSimulation`` from the same SSP), where it loads
                  (it needs the system's libtbb12); otherwise a note says why it was skipped.

``ratio_vs_libcosim``, ``ratio_vs_fmpy_ssp`` and ``ratio_vs_ecos`` are their wall time over ``ours_ssp``'s,
each from opening the FMUs to the end of the run (suffix ``_python`` for the Python controller FMU).

``bench.json``: ``rtf``, ``rtf_total``, ``rtf_lean_record``, ``ratio_vs_*``, ``controller_step_p50_us`` and
``controller_step_p99_us`` (the controller FMU's doStep in the ``ours`` run), ``master_overhead_per_step_us``
(loop time a step minus the mean doSteps), the same per controller (``rtf_native``, ``rtf_python``, ...),
``balance_fraction`` per engine, ``final_state_diff_vs_ours_ssp``, ``engines``, ``engines_by_controller``,
``plant``, ``targets`` and ``notes``.  Where the controller's step goes (estimator, QP, FMU overhead) and
how other QP solvers do on its QPs: ``benchmarks/bench_controller_step.py`` and ``benchmarks/bench_solve.py``.
"""

from .._lazy import lazy_names
from .cli import register

_HOME = {"format_table": ".report", "run_bench": ".run", "TARGETS": ".summary"}

__all__ = ["TARGETS", "format_table", "register", "run_bench"]


__getattr__ = lazy_names(__name__, _HOME)  # PEP 562: a name loads its module on first use

from .._callable import make_callable  # noqa: E402  (after the lazy names)

make_callable(__name__, "bench")  # cosim.bench(...) is cosim.api.bench(...)
