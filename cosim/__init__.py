"""Co-simulation master for the IHMPC pendulum FMUs, and its command line ``cosim``."""
