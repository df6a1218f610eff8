"""IHMPCControllerPy.fmu: the pythonfmu adapter over :class:`ihmpc_fmu.controller.PendulumController`.

``interface`` holds the variable table and the mapping of FMU parameters onto the library's
objects; ``slave_template.py`` is the thin pythonfmu slave; ``build`` packs them into the FMU.
"""
