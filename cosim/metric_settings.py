"""The metrics' settings that command lines show as defaults: here, apart from :mod:`cosim.metrics`
(numpy), so that parsing ``cosim sweep --help`` loads nothing heavy."""

DEFAULT_TRANSIENT = 1.5  # s excluded from the steady state after each set-point change
DEFAULT_FALL_DEG = 45.0  # |alpha| after the catch that counts as fallen
