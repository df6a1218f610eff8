"""The controller as native code: design data written in Python (``design``), run by a C runtime
with DAQP compiled in (``c/``), built with the system compiler (``build``), called through ctypes
(``runtime``) by the tests and benchmarks."""

#: the balance laws the native IHMPCController.fmu runs (its ``balance`` parameter offers these only)
NATIVE_BALANCE_LAWS = ("ihmpc", "lqmpc", "lqr")
