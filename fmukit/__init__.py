"""fmukit: the generic part of the project's native FMUs.

``c/fmi2_glue.c`` is a complete FMI 2.0 co-simulation implementation over a model described by a
variable table and a few hooks (``c/fmukit.h``); :mod:`.variables` turns one Python table into both
``modelDescription.xml`` and the C table; :mod:`.build` compiles and packs.  A native FMU is then its
model file (the equations, in C) and its table, as in the Modelica Reference-FMUs.
"""

from .build import BuildError, NativeFMU, build_native, find_compiler, platform
from .variables import UNITS, Var, model_description, variables_c, variables_h

__all__ = ["BuildError", "NativeFMU", "UNITS", "Var", "build_native", "find_compiler", "model_description", "platform",
           "variables_c",
           "variables_h"]
