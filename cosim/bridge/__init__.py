"""Bridge mode: the controller FMU drives a rig (or the emulator) in real time.

``cosim bridge --hardware URI --fmu PATH`` runs the co-simulation master on a wall clock with a
hardware backend in place of the plant FMU; ``cosim emulate`` serves the plant FMU as a rig on
the UDP protocol of :mod:`cosim.bridge.protocol`.  See ``docs/bridge.md``.
"""

from .._callable import make_callable

make_callable(__name__, "bridge")  # cosim.bridge(...) is cosim.api.bridge(...)
